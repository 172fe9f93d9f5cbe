"""Filtering primitives of the 2-D DTCWT: symmetric extension, separable (de)composition passes, q2c / c2q.

Two families live here:

* **Level 1, fused and in-place** (:func:`level1_analysis`, :func:`level1_synthesis`). They write into preallocated
  buffers (``out=``) and are *not* differentiable by themselves; :mod:`.transform` wraps them in
  ``torch.autograd.Function``s whose backward is the other one (the two are exact adjoints, see
  :func:`level1_kernels`). This is the hot path of DaReNeRF (J = 1, every training step).
* **Levels >= 2, plain differentiable ops** (:func:`qshift_decimate`, :func:`qshift_interpolate`, :func:`q2c`,
  :func:`c2q`, :func:`sym_pad`): autograd through ``conv2d`` / indexing gives exact adjoints.

Conventions. Images are (B, H, W) or (B, K, H, W) with B = N*C folded; "along H" filters dim -2, "along W" dim -1.
All filtering is *convolution* as in the reference (``dtcwt.numpy.lowlevel``), done as cross-correlation with the
reversed taps. Every filter runs as a depthwise ``conv2d`` (groups = channels, one kernel per channel): on CPU that
hits oneDNN's depthwise kernel, which measured ~8x faster than a single-channel conv over a folded batch or a grouped
conv with 2 inputs or 2 outputs per group; so inputs that need several filters are *duplicated* into channels rather
than using a channel multiplier, and sums of filtered bands are taken after the conv.

Symmetric extension is the reference's half-sample symmetric one (``dtcwt.utils.reflect(i, -0.5, n - 0.5)``: the
edge sample is repeated, ``... x1 x0 | x0 x1 ... x[n-1] | x[n-1] x[n-2] ...``), periodic with period 2n so that
extensions longer than the signal bounce back and forth exactly as in the reference.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

_SQRT_HALF = math.sqrt(0.5)

# On CPU, every level runs over chunks of planes (see chunk_planes). Measured on the 2-core reference machine (Xeon,
# oneDNN depthwise conv, fp32): (a) oneDNN blocks channels by 16, so a level-1 chunk should give 4*n (pass over H)
# and 2*n (pass over W) channels in whole blocks: n = 8 was fastest for 64..200 px planes, n = 4 for 512 px;
# (b) glibc serves allocations above its mmap threshold (32 MiB at most) with fresh pages whose first touch costs
# ~7x a normal memory pass, so no chunk buffer may exceed CPU_CHUNK_BYTES. CUDA runs everything in one chunk.
CPU_CHUNK_BYTES = 24 * 2**20


# ---------------------------------------------------------------------------------------------------------------
# Symmetric extension
# ---------------------------------------------------------------------------------------------------------------


def reflect_index(n: int, before: int, after: int, device: torch.device | str | None = None) -> Tensor:
    """Indices of the half-sample symmetric extension of a length-``n`` axis (cached).

    Follows ``dtcwt.utils.reflect(arange(-before, n + after), -0.5, n - 0.5)``: index ``i`` maps to ``i`` folded
    into the period ``2n`` and mirrored, so ``-1 -> 0``, ``-2 -> 1``, ``n -> n - 1``; works for any pad length.

    Args:
        n: axis length (>= 1).
        before, after: samples added at the start / end (>= 0).
        device: device of the returned tensor.

    Returns:
        int64 tensor of shape (before + n + after,).

    >>> reflect_index(3, 4, 2).tolist()
    [2, 2, 1, 0, 0, 1, 2, 2, 1]
    """
    return _reflect_index(n, before, after, torch.device("cpu" if device is None else device))


@functools.lru_cache(maxsize=256)
def _reflect_index(n: int, before: int, after: int, device: torch.device) -> Tensor:
    if n < 1 or before < 0 or after < 0:
        raise ValueError(f"reflect_index needs n >= 1 and non-negative pads, got n={n}, pads=({before}, {after})")
    i = torch.arange(-before, n + after, dtype=torch.int64)
    m = torch.remainder(i, 2 * n)  # position within one period [0, 2n)
    return torch.where(m < n, m, 2 * n - 1 - m).to(device)


def sym_pad(x: Tensor, dim: int, before: int, after: int) -> Tensor:
    """Symmetrically extend ``x`` along ``dim`` (differentiable; returns a new tensor).

    Args:
        x: any tensor.
        dim: axis to extend.
        before, after: samples added at each end.

    Returns:
        ``x`` with ``x.shape[dim] + before + after`` samples along ``dim``.

    >>> sym_pad(torch.tensor([1.0, 2.0, 3.0]), 0, 2, 1).tolist()
    [2.0, 1.0, 1.0, 2.0, 3.0, 3.0]
    """
    n = x.shape[dim]
    if before == 0 and after == 0:
        return x
    if before <= n and after <= n:
        # One bounce: concatenating flipped edge slices is cheaper than a gather (and than its scatter backward).
        parts = [x.narrow(dim, 0, before).flip(dim), x, x.narrow(dim, n - after, after).flip(dim)]
        return torch.cat(parts, dim)
    return x.index_select(dim, reflect_index(n, before, after, x.device))


def fill_sym_edges_(buf: Tensor, dim: int, pad: int) -> Tensor:
    """In place: fill ``pad`` samples at both ends of ``buf`` along ``dim`` from its interior, symmetrically.

    ``buf.shape[dim] == n + 2 * pad``; the interior ``[pad, pad + n)`` must already hold the signal.
    Not differentiable (used inside the level-1 autograd Functions only).
    """
    if pad == 0:
        return buf
    n = buf.shape[dim] - 2 * pad
    if pad <= n:
        buf.narrow(dim, 0, pad).copy_(buf.narrow(dim, pad, pad).flip(dim))
        buf.narrow(dim, pad + n, pad).copy_(buf.narrow(dim, n, pad).flip(dim))
    else:  # extension longer than the signal: bounce as the reference does
        interior = buf.narrow(dim, pad, n)
        idx = reflect_index(n, pad, pad, buf.device)
        buf.narrow(dim, 0, pad).copy_(interior.index_select(dim, idx[:pad]))
        buf.narrow(dim, pad + n, pad).copy_(interior.index_select(dim, idx[pad + n :]))
    return buf


def _dwconv(x: Tensor, kernels: Tensor, dim: int, stride: int = 1) -> Tensor:
    """Depthwise valid correlation of (B, K, L, M) with K per-channel kernels (K, k) along ``dim`` (-2 or -1)."""
    b, k_ch = x.shape[0], x.shape[1]
    taps = kernels.shape[-1]
    shape = (b * k_ch, 1, taps, 1) if dim == -2 else (b * k_ch, 1, 1, taps)
    w = kernels.to(x.dtype).repeat(b, 1).view(shape)
    st = (stride, 1) if dim == -2 else (1, stride)
    y = F.conv2d(x.reshape(1, b * k_ch, x.shape[-2], x.shape[-1]), w, stride=st, groups=b * k_ch)
    return y.view(b, k_ch, y.shape[-2], y.shape[-1])


# ---------------------------------------------------------------------------------------------------------------
# q2c / c2q (levels >= 2; level 1 has fused versions below)
# ---------------------------------------------------------------------------------------------------------------

# Orientation slot of each (band, z) output of q2c, bands ordered (lh, hl, hh):
#   lh = highpass along H, lowpass along W -> (15 deg, 165 deg) = slots (0, 5)
#   hl = lowpass along H, highpass along W -> (75 deg, 105 deg) = slots (2, 3)
#   hh = highpass along both             -> (45 deg, 135 deg) = slots (1, 4)
# as in dtcwt.numpy.transform2d (Yh[:, :, 0:6:5], [2:4], [1:5:3]).
BAND_SLOTS: tuple[tuple[int, int], ...] = ((0, 5), (2, 3), (1, 4))
_Q2C_ORDER = (0, 4, 2, 3, 5, 1)  # slot -> index into the flattened (band, z) list
_C2Q_ORDER = (0, 5, 2, 3, 1, 4)  # (band, z) -> slot


@functools.lru_cache(maxsize=32)
def _order_index(order: tuple[int, ...], device: torch.device) -> Tensor:
    return torch.tensor(order, dtype=torch.int64, device=device)


def q2c(y: Tensor) -> Tensor:
    """Quads to complex pairs: (B, 3, H, W) real bands (lh, hl, hh) -> (B, 6, H/2, W/2, 2) oriented subbands.

    With the 2x2 quad ``a b / c d`` of a band (a = y[0::2, 0::2], ...), ``z1 = (a - d) + i (b + c)`` and
    ``z2 = (a + d) + i (b - c)``, both scaled by 1/sqrt(2) (Kingsbury's q2c, ``dtcwt.numpy.transform2d.q2c``).
    The last axis holds (real, imaginary). Differentiable.
    """
    b, nb, h2, w2 = y.shape
    q = y.reshape(b, nb, h2 // 2, 2, w2 // 2, 2)
    a, bb, c, d = q[:, :, :, 0, :, 0], q[:, :, :, 0, :, 1], q[:, :, :, 1, :, 0], q[:, :, :, 1, :, 1]
    z1 = torch.stack((a - d, bb + c), dim=-1)
    z2 = torch.stack((a + d, bb - c), dim=-1)
    z = torch.stack((z1, z2), dim=2).reshape(b, 2 * nb, h2 // 2, w2 // 2, 2) * _SQRT_HALF
    return z.index_select(1, _order_index(_Q2C_ORDER, y.device))


def c2q(z: Tensor) -> Tensor:
    """Complex pairs to quads, the exact inverse (and adjoint) of :func:`q2c`: (B, 6, h, w, 2) -> (B, 3, 2h, 2w).

    For the pair (w1 = r1 + i i1, w2 = r2 + i i2) of a band: ``a = (r1 + r2)``, ``b = (i1 + i2)``,
    ``c = (i1 - i2)``, ``d = (r2 - r1)``, all times 1/sqrt(2) (``dtcwt.numpy.transform2d.c2q``). Differentiable.
    """
    b, _, h, w, _ = z.shape
    p = z.index_select(1, _order_index(_C2Q_ORDER, z.device)).view(b, 3, 2, h, w, 2) * _SQRT_HALF
    w1, w2 = p[:, :, 0], p[:, :, 1]
    top = w1 + w2  # (a, b) = (r1 + r2, i1 + i2)
    diff = w1 - w2  # (r1 - r2, i1 - i2)
    bottom = torch.stack((diff[..., 1], -diff[..., 0]), dim=-1)  # (c, d)
    return torch.stack((top, bottom), dim=3).reshape(b, 3, 2 * h, 2 * w)


# ---------------------------------------------------------------------------------------------------------------
# Q-shift (levels >= 2) decimation / interpolation
# ---------------------------------------------------------------------------------------------------------------


class QShiftKernels(NamedTuple):
    """Polyphase correlation kernels for one q-shift filter bank (see :func:`qshift_kernels`)."""

    dec: Tensor  # (4, m): outputs [lowpass even, lowpass odd, highpass even, highpass odd], stride 2
    dec_src: tuple[int, ...]  # (4,): which polyphase component (0 even, 1 odd) of the extended input each reads
    inter: Tensor  # (2, 4, m/2 + 1): [g0 pair, g1 pair] x output phase 0..3, stride 1
    inter_src: tuple[tuple[int, ...], ...]  # (2, 4): polyphase component read by each (pair, phase)
    taps: int  # m


def _dec_pair(ha: Tensor, hb: Tensor) -> tuple[Tensor, tuple[int, int]]:
    """Kernels (2, m) and sources for ``coldfilt(X, ha, hb)``: output even samples, odd samples.

    The reference (``dtcwt.numpy.lowlevel.coldfilt``) computes, for X with r % 4 == 0 and even-length filters,
    ``Ya[n] = sum_j ha[j] X[refl(4n + m - 2j)]`` and ``Yb[n] = sum_j hb[j] X[refl(4n + m + 1 - 2j)]`` (tree a on the
    even samples, tree b on the odd ones), then interleaves them: Ya first when ``sum(ha * hb) > 0``, else Yb first.
    With Xe = X extended by m - 2 samples per side and E, O = Xe[0::2], Xe[1::2]: ``Ya[n] = sum_j ha[j]
    E[2n + m-1 - j]``, i.e. a stride-2 correlation of E with the reversed ha (and of O with the reversed hb).
    """
    ka, kb = ha.flip(0), hb.flip(0)
    if float((ha * hb).sum()) > 0:
        return torch.stack((ka, kb)), (0, 1)
    return torch.stack((kb, ka)), (1, 0)


def _inter_pair(ha: Tensor, hb: Tensor) -> tuple[Tensor, tuple[int, int, int, int]]:
    """Kernels (4, m/2 + 1) and sources for ``colifilt(X, ha, hb)``: output phases 4n, 4n+1, 4n+2, 4n+3.

    The reference (``dtcwt.numpy.lowlevel.colifilt``) upsamples by 2 with tree a on output phases 0 and 2 and tree b
    on 1 and 3. Writing its index arithmetic out on X extended by m/2 samples per side (Xe), with
    ``da, db = (0, 1) if sum(ha * hb) > 0 else (1, 0)``:

    * m/2 even: ``Y[4n] = sum_k ha[2k+1] Xe[2n + m-1 - 2k - db]``, ``Y[4n+2] = sum_k ha[2k] Xe[2n + m+1 - 2k - db]``
      (and phases 1, 3 likewise with hb, da);
    * m/2 odd: ``Y[4n] = sum_k ha[2k] Xe[2n + m - 2k - db]``, ``Y[4n+2] = sum_k ha[2k+1] Xe[2n + m - 2k - db]``.

    So phase p reads one polyphase component S = Xe[c % 2 :: 2] (c its offset above): ``Y[4n+p] = sum_k f[2k + q]
    S[n + c // 2 - k]``, a stride-1 correlation with taps at ``c // 2 - k``; c // 2 is m/2 - 1 or m/2, so a common
    window of m/2 + 1 taps holds every phase.
    """
    m = ha.numel()
    da, db = (0, 1) if float((ha * hb).sum()) > 0 else (1, 0)
    k = torch.arange(m // 2, device=ha.device)
    out = ha.new_zeros(4, m // 2 + 1)
    if (m // 2) % 2 == 0:
        spec = ((ha, 1, m - 1 - db), (hb, 1, m - 1 - da), (ha, 0, m + 1 - db), (hb, 0, m + 1 - da))
    else:
        spec = ((ha, 0, m - db), (hb, 0, m - da), (ha, 1, m - db), (hb, 1, m - da))
    for phase, (h, parity, offset) in enumerate(spec):
        out[phase, offset // 2 - k] = h[2 * k + parity]
    return out, tuple(offset % 2 for _, _, offset in spec)


def qshift_kernels(h0a: Tensor, h0b: Tensor, h1a: Tensor, h1b: Tensor, g0a: Tensor, g0b: Tensor,
                   g1a: Tensor, g1b: Tensor) -> QShiftKernels:
    """Build the decimation and interpolation kernels of a q-shift bank (same dtype as the filters).

    The reference calls ``coldfilt(X, h0b, h0a)`` / ``coldfilt(X, h1b, h1a)`` in the forward transform and
    ``colifilt(X, g0b, g0a)`` / ``colifilt(X, g1b, g1a)`` in the inverse; the argument order is kept here.
    """
    m = h0a.numel()
    if m % 2 or any(f.numel() != m for f in (h0b, h1a, h1b, g0a, g0b, g1a, g1b)):
        raise ValueError(f"q-shift filters must all have the same even length, got {m}")
    (d0, s0), (d1, s1) = _dec_pair(h0b, h0a), _dec_pair(h1b, h1a)
    (i0, t0), (i1, t1) = _inter_pair(g0b, g0a), _inter_pair(g1b, g1a)
    return QShiftKernels(
        dec=torch.cat((d0, d1)), dec_src=s0 + s1, inter=torch.stack((i0, i1)), inter_src=(t0, t1), taps=m
    )


def _polyphase(xe: Tensor, dim: int, sources: tuple[int, ...], axis: int) -> Tensor:
    """Stack ``xe[..., src::2 along dim]`` for each src into a new axis ``axis`` (one copy)."""
    parts = (xe[..., 0::2, :], xe[..., 1::2, :]) if dim == -2 else (xe[..., 0::2], xe[..., 1::2])
    return torch.stack([parts[s] for s in sources], dim=axis)


def qshift_decimate(x: Tensor, kernels: QShiftKernels, dim: int) -> Tensor:
    """Lowpass and highpass q-shift analysis along ``dim`` with decimation by 2 (differentiable).

    Args:
        x: (B, K, L, M); the filtered axis length must be a multiple of 4.
        kernels: from :func:`qshift_kernels`.
        dim: -2 (along H) or -1 (along W).

    Returns:
        (B, K, 2, L', M') with the [lowpass, highpass] outputs on axis 2 and the filtered axis halved; the two
        trees' outputs interleaved in alternate samples as in the reference ``coldfilt``.
    """
    b, nk = x.shape[:2]
    m = kernels.taps
    r = x.shape[dim]
    if r % 4:
        raise ValueError(f"qshift_decimate needs a length that is a multiple of 4 along dim {dim}, got {r}")
    xe = sym_pad(x, dim, m - 2, m - 2)
    # Four channels (low even/odd, high even/odd), each reading one polyphase component: one depthwise conv.
    xd = _polyphase(xe, dim, kernels.dec_src, axis=2)  # (B, K, 4, ., .)
    xd = xd.reshape(b, nk * 4, xd.shape[-2], xd.shape[-1])
    y = _dwconv(xd, kernels.dec.repeat(nk, 1), dim, stride=2)  # (B, 4K, L/4, M) or (B, 4K, L, M/4)
    if dim == -2:
        y = y.view(b, nk, 2, 2, r // 4, y.shape[-1]).permute(0, 1, 2, 4, 3, 5)
        return y.reshape(b, nk, 2, r // 2, y.shape[-1])
    y = y.view(b, nk, 2, 2, y.shape[-2], r // 4).permute(0, 1, 2, 4, 5, 3)
    return y.reshape(b, nk, 2, y.shape[3], r // 2)


def qshift_interpolate(x: Tensor, kernels: QShiftKernels, dim: int) -> Tensor:
    """Q-shift synthesis along ``dim`` with upsampling by 2, summing a lowpass and a highpass input (differentiable).

    Args:
        x: (B, P, 2, L, M): P independent pairs; ``x[:, :, 0]`` is filtered with the g0 pair, ``x[:, :, 1]`` with
            the g1 pair, and the two results are added (``colifilt(a, g0b, g0a) + colifilt(b, g1b, g1a)``).
            The filtered axis length must be even.
        kernels: from :func:`qshift_kernels`.
        dim: -2 (along H) or -1 (along W).

    Returns:
        (B, P, L', M') with the filtered axis doubled.
    """
    b, npair = x.shape[:2]
    m = kernels.taps
    lh, lw = x.shape[-2], x.shape[-1]
    r = lh if dim == -2 else lw
    if r % 2:
        raise ValueError(f"qshift_interpolate needs an even length along dim {dim}, got {r}")
    xe = sym_pad(x, dim, m // 2, m // 2)  # (B, P, 2, ., .)
    # 8 channels per pair: (member, output phase), each reading one polyphase component of its member.
    xd = torch.cat([_polyphase(xe[:, :, t], dim, kernels.inter_src[t], axis=2) for t in (0, 1)], dim=2)
    xd = xd.reshape(b, npair * 8, xd.shape[-2], xd.shape[-1])
    y = _dwconv(xd, kernels.inter.reshape(8, -1).repeat(npair, 1), dim, stride=1)
    y = y.view(b, npair, 2, 4, y.shape[-2], y.shape[-1]).sum(dim=2)  # (B, P, 4 phases, ., .)
    if dim == -2:
        return y.permute(0, 1, 3, 2, 4).reshape(b, npair, 2 * r, lw)
    return y.permute(0, 1, 3, 4, 2).reshape(b, npair, lh, 2 * r)


# ---------------------------------------------------------------------------------------------------------------
# Level 1 (fused, non-differentiable kernels used by the autograd Functions in .transform)
# ---------------------------------------------------------------------------------------------------------------


USE_NATIVE = True
"""Use the compiled CPU level-1 kernels (kernels/dtcwt_cpu.cpp) when they build; the PyTorch code below is their
reference twin (tests compare the two) and the path on other devices."""


def _native():  # imported lazily: the compiled module is optional
    from darenerf_plugin.kernels import native

    return native.load()


def _use_native(t: Tensor) -> bool:
    return USE_NATIVE and t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64) and \
        _native() is not None


class Level1Kernels(NamedTuple):
    """Depthwise correlation kernels of the two level-1 passes (see :func:`level1_kernels`)."""

    two: Tensor  # (2, k): [f0, f1] reversed, zero-padded to the common odd length k
    four: Tensor  # (4, k): [f0, f1 / sqrt2, f0 / sqrt2, f1 / sqrt2] for the bands (ll, lh, hl, hh)
    pad: int  # k // 2


def level1_kernels(f0: Tensor, f1: Tensor) -> Level1Kernels:
    """Kernels for the fused level-1 passes from a lowpass/highpass pair (odd lengths).

    ``two`` filters one image into (lowpass, highpass); ``four`` filters the four bands (ll, lh, hl, hh) of the other
    direction, with the q2c / c2q factor 1/sqrt(2) folded into the three highpass bands so the fused q2c / c2q are
    pure sums and differences. The reference's ``colfilter`` is a convolution; correlation with the reversed taps is
    the same thing. Shorter filters are centred in the common length (both lengths are odd).

    For a symmetric filter, "extend symmetrically, then correlate" is a self-adjoint operator (its matrix
    ``M[i, j] = h(j - i) + h(-1 - i - j) + h(2n - 1 - i - j)`` is symmetric when h is). So
    :func:`level1_synthesis` with the same kernels is the exact adjoint of :func:`level1_analysis`: the backward of
    each is the other one. All biort filters here are symmetric (``antonini``'s stored taps to 4e-15).
    """
    k = max(f0.numel(), f1.numel())
    if f0.numel() % 2 == 0 or f1.numel() % 2 == 0:
        raise ValueError(f"level-1 filters must have odd lengths, got {f0.numel()} and {f1.numel()}")

    def centred(f: Tensor) -> Tensor:
        d = (k - f.numel()) // 2
        return F.pad(f.flip(0), (d, d))

    c0, c1 = centred(f0), centred(f1)
    two = torch.stack((c0, c1))
    four = torch.stack((c0, c1 * _SQRT_HALF, c0 * _SQRT_HALF, c1 * _SQRT_HALF))
    return Level1Kernels(two=two, four=four, pad=k // 2)


def chunk_planes(b: int, per_item_bytes: int, device: torch.device) -> int:
    """Planes per CPU chunk (``per_item_bytes``: one plane's largest buffer); all ``b`` on other devices."""
    if device.type != "cpu":
        return b
    for n in (8, 4, 2):
        if n * per_item_bytes <= CPU_CHUNK_BYTES:
            return min(b, n)
    return 1


def level1_analysis(x: Tensor, kernels: Level1Kernels) -> tuple[Tensor, Tensor]:
    """Level-1 forward DTCWT of even-sized images, fused; not differentiable.

    Filters along W into (lo, hi), then along H, giving ll, lh, hl, hh at full resolution (no decimation, as in
    Kingsbury's level 1), then q2c on the three highpass bands.

    Args:
        x: (B, H, W) with H, W even.
        kernels: :func:`level1_kernels` of (h0o, h1o).

    Returns:
        ll (B, H, W) and highpass (B, 6, H/2, W/2, 2).
    """
    bsz, hh_, ww = x.shape
    p = kernels.pad
    two, four = kernels.two.to(x.dtype), kernels.four.to(x.dtype)
    if _use_native(x):
        ll, yh = _native().dtcwt_l1_analysis(x.contiguous(), two.contiguous(), four.contiguous())
        return ll, yh
    ll = x.new_empty(bsz, hh_, ww)
    yh = x.new_empty(bsz, 6, hh_ // 2, ww // 2, 2)
    cb = chunk_planes(bsz, 4 * (hh_ + 2 * p) * ww * x.element_size(), x.device)
    w_two, w_four = _repeat_kernels(two, four, cb)
    for s in range(0, bsz, cb):
        n = min(cb, bsz - s)
        if n != cb:
            w_two, w_four = _repeat_kernels(two, four, n)
        xs = x[s : s + n]
        # Pass 1, along W: x duplicated into 2 channels of a W-padded buffer, filtered by [f0, f1].
        pw = x.new_empty(n, 2, hh_, ww + 2 * p)
        pw[..., p : p + ww].copy_(xs.unsqueeze(1).expand(n, 2, hh_, ww))
        fill_sym_edges_(pw, 3, p)
        y1 = F.conv2d(pw.view(1, 2 * n, hh_, ww + 2 * p), w_two.view(2 * n, 1, 1, -1), groups=2 * n)
        # Pass 2, along H: each of (lo, hi) duplicated into 2 channels of an H-padded buffer -> (ll, lh, hl, hh).
        ph = x.new_empty(n, 2, 2, hh_ + 2 * p, ww)
        ph[..., p : p + hh_, :].copy_(y1.view(n, 2, 1, hh_, ww).expand(n, 2, 2, hh_, ww))
        fill_sym_edges_(ph, 3, p)
        y2 = F.conv2d(ph.view(1, 4 * n, hh_ + 2 * p, ww), w_four.view(4 * n, 1, -1, 1), groups=4 * n)
        y2 = y2.view(n, 4, hh_, ww)
        ll[s : s + n].copy_(y2[:, 0])
        _q2c_into(y2[:, 1:], yh[s : s + n])
    return ll, yh


def level1_synthesis(ll: Tensor, yh: Tensor, kernels: Level1Kernels) -> Tensor:
    """Level-1 inverse DTCWT, fused; not differentiable.

    c2q on the six subbands gives lh, hl, hh; ``(ll, lh)`` are filtered along H by (g0, g1) and summed, likewise
    ``(hl, hh)``; the two results are filtered along W by (g0, g1) and summed (``dtcwt.numpy.transform2d``,
    ``Transform2d.inverse``, level 1).

    Args:
        ll: (B, H, W), H and W even.
        yh: (B, 6, H/2, W/2, 2).
        kernels: :func:`level1_kernels` of (g0o, g1o).

    Returns:
        (B, H, W).
    """
    bsz, hh_, ww = ll.shape
    p = kernels.pad
    two, four = kernels.two.to(ll.dtype), kernels.four.to(ll.dtype)
    if _use_native(ll):
        return _native().dtcwt_l1_synthesis(ll.contiguous(), yh.contiguous(), two.contiguous(), four.contiguous())
    out = ll.new_empty(bsz, hh_, ww)
    cb = chunk_planes(bsz, 4 * (hh_ + 2 * p) * ww * ll.element_size(), ll.device)
    w_two, w_four = _repeat_kernels(two, four, cb)
    for s in range(0, bsz, cb):
        n = min(cb, bsz - s)
        if n != cb:
            w_two, w_four = _repeat_kernels(two, four, n)
        # Pass 1, along H: (ll, lh, hl, hh) in the interior of an H-padded buffer.
        ph = ll.new_empty(n, 4, hh_ + 2 * p, ww)
        ph[:, 0, p : p + hh_].copy_(ll[s : s + n])
        _c2q_into(yh[s : s + n], ph[:, 1:, p : p + hh_])
        fill_sym_edges_(ph, 2, p)
        y1 = F.conv2d(ph.view(1, 4 * n, hh_ + 2 * p, ww), w_four.view(4 * n, 1, -1, 1), groups=4 * n)
        y1 = y1.view(n, 2, 2, hh_, ww)
        # Pass 2, along W: the sums (ll*g0 + lh*g1, hl*g0 + hh*g1) written into a W-padded buffer.
        pw = ll.new_empty(n, 2, hh_, ww + 2 * p)
        torch.add(y1[:, :, 0], y1[:, :, 1], out=pw[..., p : p + ww])
        fill_sym_edges_(pw, 3, p)
        y2 = F.conv2d(pw.view(1, 2 * n, hh_, ww + 2 * p), w_two.view(2 * n, 1, 1, -1), groups=2 * n)
        y2 = y2.view(n, 2, hh_, ww)
        torch.add(y2[:, 0], y2[:, 1], out=out[s : s + n])
    return out


def _repeat_kernels(two: Tensor, four: Tensor, n: int) -> tuple[Tensor, Tensor]:
    return two.repeat(n, 1), four.repeat(n, 1)


def _q2c_into(bands: Tensor, yh: Tensor) -> None:
    """Unscaled q2c of (B, 3, H, W) bands (lh, hl, hh) written into yh (B, 6, H/2, W/2, 2).

    The 1/sqrt(2) is folded into the kernels. Four strided elementwise ops per band: measured ~2x faster than
    building (d, -c) with ``flip`` and combining complex pairs.
    """
    b, _, h2, w2 = bands.shape
    q = bands.reshape(b, 3, h2 // 2, 2, w2 // 2, 2)
    for j, (s1, s2) in enumerate(BAND_SLOTS):
        a, bb, c, d = q[:, j, :, 0, :, 0], q[:, j, :, 0, :, 1], q[:, j, :, 1, :, 0], q[:, j, :, 1, :, 1]
        torch.sub(a, d, out=yh[:, s1, ..., 0])  # z1 = (a - d) + i (b + c)
        torch.add(bb, c, out=yh[:, s1, ..., 1])
        torch.add(a, d, out=yh[:, s2, ..., 0])  # z2 = (a + d) + i (b - c)
        torch.sub(bb, c, out=yh[:, s2, ..., 1])


def _c2q_into(yh: Tensor, bands: Tensor) -> None:
    """Unscaled c2q of yh (B, 6, h, w, 2) written into the (B, 3, 2h, 2w) view ``bands`` (lh, hl, hh)."""
    b, _, h, w, _ = yh.shape
    q = bands.unflatten(2, (h, 2)).unflatten(4, (w, 2))  # (B, 3, h, 2, w, 2) view of the buffer
    for j, (s1, s2) in enumerate(BAND_SLOTS):
        w1, w2 = yh[:, s1], yh[:, s2]
        torch.add(w1, w2, out=q[:, j, :, 0])  # (a, b) = (r1 + r2, i1 + i2)
        torch.sub(w1[..., 1], w2[..., 1], out=q[:, j, :, 1, :, 0])  # c = i1 - i2
        torch.sub(w2[..., 0], w1[..., 0], out=q[:, j, :, 1, :, 1])  # d = r2 - r1
