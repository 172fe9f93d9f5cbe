"""Thin ``nn.Module`` wrappers around :func:`.transform.dtcwt_forward` / :func:`.transform.dtcwt_inverse`.

They hold only the configuration (level count, filter names): the filters are fetched per call from a cache keyed
by (name, dtype, device), so the modules have no buffers, nothing of theirs lands in a ``state_dict``, and
``.to(device)`` / ``.double()`` need not touch them.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from darenerf_plugin.wavelets.filters import DEFAULT_BIORT, DEFAULT_QSHIFT, Biort, QShift, check_biort, check_qshift
from darenerf_plugin.wavelets.transform import _check_levels, dtcwt_forward, dtcwt_inverse


class DTCWTForward(nn.Module):
    """Forward 2-D DTCWT as a module (see :func:`.transform.dtcwt_forward` for shapes).

    Args:
        levels: number of levels J >= 1 (DaReNeRF uses 1).
        biort: level-1 filters.
        qshift: level>=2 filters.

    >>> import torch
    >>> lowpass, highpasses = DTCWTForward(levels=1)(torch.randn(1, 2, 16, 16))
    >>> tuple(highpasses[0].shape)
    (1, 2, 6, 8, 8, 2)
    """

    def __init__(self, levels: int = 1, biort: Biort = DEFAULT_BIORT, qshift: QShift = DEFAULT_QSHIFT):
        super().__init__()
        self.levels = _check_levels(levels)
        self.biort = check_biort(biort)
        self.qshift = check_qshift(qshift)

    def forward(self, x: Tensor) -> tuple[Tensor, list[Tensor]]:
        """(N, C, H, W) -> (lowpass, [highpass per level])."""
        return dtcwt_forward(x, self.levels, self.biort, self.qshift)

    def extra_repr(self) -> str:
        return f"levels={self.levels}, biort={self.biort!r}, qshift={self.qshift!r}"


class DTCWTInverse(nn.Module):
    """Inverse 2-D DTCWT as a module; the level count is ``len(highpasses)`` (see :func:`.transform.dtcwt_inverse`).

    Args:
        biort: level-1 filters (must match the forward transform).
        qshift: level>=2 filters.

    >>> import torch
    >>> fwd, inv = DTCWTForward(), DTCWTInverse()
    >>> x = torch.randn(1, 2, 16, 16)
    >>> bool((inv(*fwd(x)) - x).abs().max() < 1e-5)
    True
    """

    def __init__(self, biort: Biort = DEFAULT_BIORT, qshift: QShift = DEFAULT_QSHIFT):
        super().__init__()
        self.biort = check_biort(biort)
        self.qshift = check_qshift(qshift)

    def forward(self, lowpass: Tensor, highpasses: Sequence[Tensor | None]) -> Tensor:
        """(lowpass, [highpass per level]) -> images."""
        return dtcwt_inverse(lowpass, highpasses, self.biort, self.qshift)

    def extra_repr(self) -> str:
        return f"biort={self.biort!r}, qshift={self.qshift!r}"
