"""Ray geometry: pixel rays, lens undistortion, ray/box clipping and the NDC warp (pure tensor functions)."""

import torch
from jaxtyping import Bool, Float
from torch import Tensor


NEWTON_TOLERANCE = 1e-6
"""Round-trip error (normalised image units: 1e-3 px at a focal length of 1000 px) of the fixed-point undistortion
above which :func:`undistort_points` runs Newton's method too."""


def undistort_points(
    xd: Float[Tensor, " r"], yd: Float[Tensor, " r"], dist: Float[Tensor, "r 4"], iterations: int = 20
) -> tuple[Tensor, Tensor]:
    """Invert the OpenCV radial-tangential model (k1, k2, p1, p2) on normalised image coordinates.

    Fixed-point iteration as in OpenCV's ``cvUndistortPoints``: x = (xd - dx(x)) / radial(x). Converges for the
    mild distortion of photographs (|k1| r^2 well below 1); 20 iterations give < 1e-7 px residuals there.
    As in OpenCV (undistortPoints regression 14583), a point whose iterate reaches a non-positive (or non-finite)
    radial factor has no inverse there: it keeps its distorted coordinates instead of dividing by zero (NaN).

    Strong barrel distortion (a wide-angle lens, e.g. k1 = -0.35, k2 = 0.12 at a normalised corner radius of 1.4)
    is invertible, but there the fixed-point map is not a contraction and its iterate oscillates hundreds of pixels
    off. Newton's method on the same equations, started at the distorted point, converges there; each point keeps
    whichever of the two answers distorts back closer to it (Newton's only where its radial factor stays positive),
    so photographic distortion and points without an inverse are answered as before.
    """
    k1, k2, p1, p2 = dist.unbind(-1)
    x, y = xd.clone(), yd.clone()
    ok = torch.ones_like(xd, dtype=torch.bool)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        ok = ok & (radial > 0)
        radial = torch.where(ok, radial, torch.ones_like(radial))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = torch.where(ok, (xd - dx) / radial, xd)
        y = torch.where(ok, (yd - dy) / radial, yd)

    def residual(u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        du, dv = distort_points(u, v, dist)
        return du - xd, dv - yd

    fpx, fpy = residual(x, y)
    fp_err = torch.nan_to_num(fpx * fpx + fpy * fpy, nan=float("inf"))
    # photographic distortion converges above: Newton (20 more iterations over the batch) only when it did not
    if not bool((fp_err > NEWTON_TOLERANCE**2).any()):
        return x, y
    nx, ny = xd.clone(), yd.clone()
    for _ in range(iterations):
        fx, fy = residual(nx, ny)
        r2 = nx * nx + ny * ny
        radial = 1 + k1 * r2 + k2 * r2 * r2
        g = 2 * (k1 + 2 * k2 * r2)  # d radial / d(u, v) = g * (u, v)
        # the Jacobian of distort_points; its off-diagonal terms are equal
        j11 = radial + g * nx * nx + 2 * p1 * ny + 6 * p2 * nx
        j12 = g * nx * ny + 2 * p1 * nx + 2 * p2 * ny
        j22 = radial + g * ny * ny + 6 * p1 * ny + 2 * p2 * nx
        det = j11 * j22 - j12 * j12
        step = torch.isfinite(det) & (det.abs() > 1e-12)
        det = torch.where(step, det, torch.ones_like(det))
        nx = torch.where(step, nx - (j22 * fx - j12 * fy) / det, nx)
        ny = torch.where(step, ny - (j11 * fy - j12 * fx) / det, ny)
    nfx, nfy = residual(nx, ny)
    r2 = nx * nx + ny * ny
    newton = (torch.isfinite(nfx) & torch.isfinite(nfy) & (1 + k1 * r2 + k2 * r2 * r2 > 0)
              & (nfx * nfx + nfy * nfy < fp_err))
    return torch.where(newton, nx, x), torch.where(newton, ny, y)


def distort_points(
    x: Float[Tensor, " r"], y: Float[Tensor, " r"], dist: Float[Tensor, "r 4"]
) -> tuple[Tensor, Tensor]:
    """OpenCV's radial-tangential model (k1, k2, p1, p2): undistorted to distorted normalised image coordinates
    (the forward map that :func:`undistort_points` inverts)."""
    k1, k2, p1, p2 = dist.unbind(-1)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y


def fisheye_distort(
    ray: Float[Tensor, "r 3"], k: Float[Tensor, "r 4"]
) -> tuple[Tensor, Tensor]:
    """OpenCV's fisheye model: a ray in OpenCV camera axes to distorted normalised image coordinates (the forward map
    that :func:`fisheye_angles` inverts)."""
    k1, k2, k3, k4 = k.unbind(-1)
    x, y, z = ray.unbind(-1)
    rho = torch.sqrt(x * x + y * y)
    theta = torch.atan2(rho, z)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = torch.where(rho > 1e-12, theta_d / rho.clamp(min=1e-12), torch.ones_like(rho))
    return x * scale, y * scale


def fisheye_angles(
    xd: Float[Tensor, " r"], yd: Float[Tensor, " r"], k: Float[Tensor, "r 4"], iterations: int = 20
) -> tuple[Tensor, Tensor, Tensor]:
    """Invert the OpenCV fisheye model on normalised image coordinates.

    OpenCV's fisheye (equidistant) model maps the angle theta off the optical axis to the image radius
    ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` (``cv::fisheye``); nerfstudio's
    OPENCV_FISHEYE cameras follow it. theta is found by Newton's method from theta_d (as ``cv::fisheye::
    undistortPoints``), clamped to [0, pi].

    Returns:
        (sin theta * xd / r_d, sin theta * yd / r_d, cos theta): the unit ray in OpenCV camera axes.
    """
    k1, k2, k3, k4 = k.unbind(-1)
    rd = torch.sqrt(xd * xd + yd * yd)
    theta = rd.clone()
    for _ in range(iterations):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - rd
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        theta = torch.where(df.abs() > 1e-12, theta - f / torch.where(df.abs() > 1e-12, df, torch.ones_like(df)),
                            theta).clamp(0, torch.pi)
    s = torch.where(rd > 1e-12, torch.sin(theta) / rd.clamp(min=1e-12), torch.ones_like(rd))
    return xd * s, yd * s, torch.cos(theta)


def undistortion_error_px(
    fx: Float[Tensor, " n"],
    fy: Float[Tensor, " n"],
    cx: Float[Tensor, " n"],
    cy: Float[Tensor, " n"],
    width: Tensor,
    height: Tensor,
    distortion: Float[Tensor, "n 4"],
    fisheye: Bool[Tensor, " n"] | None = None,
    per_edge: int = 16,
) -> Float[Tensor, " n"]:
    """Per camera, the largest round-trip error in pixels of the ray generator over the image border (where
    distortion is strongest): each border pixel centre's ray from :func:`pixel_rays` is projected back through the
    forward lens model (:func:`distort_points`, or :func:`fisheye_distort` for fisheye cameras) and compared with
    the pixel, in float64.

    A photograph's calibration inverts to well below 1e-3 px; a model that the fixed-point (or Newton) iteration
    cannot invert inside the image (a radial factor that reaches 0, coefficients orders of magnitude off) comes back
    pixels to thousands of pixels away, and every ray near that border would point elsewhere than its pixel.
    """
    n = fx.shape[0]
    f64 = torch.float64
    s = torch.linspace(0.0, 1.0, per_edge, dtype=f64)
    w, h = width.to(f64)[:, None], height.to(f64)[:, None]
    zero = torch.zeros_like(s)
    # border pixels (column, row indices): top and bottom rows, left and right columns
    cols = torch.cat([s * (w - 1), s * (w - 1), zero + 0 * w, (w - 1) + zero], dim=1)
    rows = torch.cat([zero + 0 * h, (h - 1) + zero, s * (h - 1), s * (h - 1)], dim=1)
    m = cols.shape[1]
    each = lambda t: t.to(f64)[:, None].expand(n, m).reshape(-1)  # noqa: E731
    dist = distortion.to(f64)[:, None, :].expand(n, m, 4).reshape(-1, 4)
    fish = None if fisheye is None else fisheye[:, None].expand(n, m).reshape(-1)
    c2w = torch.eye(4, dtype=f64)[:3].expand(n * m, 3, 4)
    _, d = pixel_rays(c2w, each(fx), each(fy), each(cx), each(cy), cols.reshape(-1), rows.reshape(-1), dist, fish)
    ray = d * torch.tensor([1.0, -1.0, -1.0], dtype=f64)  # OpenGL camera axes to OpenCV's
    xd, yd = distort_points(ray[:, 0] / ray[:, 2], ray[:, 1] / ray[:, 2], dist)
    if fish is not None and bool(fish.any()):
        fxd, fyd = fisheye_distort(ray, dist)
        xd, yd = torch.where(fish, fxd, xd), torch.where(fish, fyd, yd)
    u = (xd * each(fx) + each(cx)).reshape(n, m)
    v = (yd * each(fy) + each(cy)).reshape(n, m)
    err = torch.sqrt((u - (cols + 0.5)) ** 2 + (v - (rows + 0.5)) ** 2)
    err = torch.where(torch.isfinite(err), err, torch.full_like(err, float("inf")))
    return err.amax(dim=1)


def pixel_rays(
    c2w: Float[Tensor, "r 3 4"],
    fx: Float[Tensor, " r"],
    fy: Float[Tensor, " r"],
    cx: Float[Tensor, " r"],
    cy: Float[Tensor, " r"],
    cols: Tensor,
    rows: Tensor,
    distortion: Float[Tensor, "r 4"] | None = None,
    fisheye: Bool[Tensor, " r"] | None = None,
) -> tuple[Float[Tensor, "r 3"], Float[Tensor, "r 3"]]:
    """Rays through pixel centres.

    Pixel (col u, row v) covers [u, u+1) x [v, v+1), so its centre is (u + 0.5, v + 0.5) (nerfstudio, HexPlane and
    K-Planes use centres; original NeRF used corners). The camera-space direction is ((x - cx)/fx, -(y - cy)/fy,
    -1) in OpenGL axes (y up, looking down -z). Rays with ``fisheye`` set use the OpenCV fisheye model with
    ``distortion`` = (k1, k2, k3, k4) instead (:func:`fisheye_angles`).

    Returns:
        origins (R, 3) and unit directions (R, 3) in world space.
    """
    x = (cols.to(fx.dtype) + 0.5 - cx) / fx
    y = (rows.to(fx.dtype) + 0.5 - cy) / fy
    z = torch.ones_like(x)
    if distortion is not None:
        dist = distortion.to(fx.dtype)
        if fisheye is not None and bool(fisheye.any()):
            ux, uy = undistort_points(x, y, torch.where(fisheye[:, None], torch.zeros_like(dist), dist))
            fx_, fy_, fz_ = fisheye_angles(x, y, torch.where(fisheye[:, None], dist, torch.zeros_like(dist)))
            x, y, z = torch.where(fisheye, fx_, ux), torch.where(fisheye, fy_, uy), torch.where(fisheye, fz_, z)
        else:
            x, y = undistort_points(x, y, dist)
    d_cam = torch.stack([x, -y, -z], dim=-1)
    d = torch.einsum("rij,rj->ri", c2w[:, :3, :3], d_cam)
    d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
    return c2w[:, :3, 3].expand_as(d).contiguous(), d


def ray_box_intersect(
    origins: Float[Tensor, "r 3"],
    dirs: Float[Tensor, "r 3"],
    aabb: Float[Tensor, "2 3"],
    near: float,
    far: float,
) -> tuple[Float[Tensor, " r"], Float[Tensor, " r"], Bool[Tensor, " r"]]:
    """Clip rays to an axis-aligned box (slab method) and to [near, far].

    Direction components that are exactly zero are handled without producing NaN: such a ray is inside the slab of
    that axis for every t if its origin is, and never otherwise. Rays that start inside the box get t_min = near.

    Returns:
        t_min, t_max (R,) and ``hit`` (R,): True where the clipped interval is non-empty. For missed rays
        t_min = t_max (an empty interval), so downstream sampling produces no valid samples.
    """
    lo, hi = aabb[0], aabb[1]
    zero = dirs == 0
    safe = torch.where(zero, torch.ones_like(dirs), dirs)
    t0 = (lo - origins) / safe
    t1 = (hi - origins) / safe
    tn = torch.minimum(t0, t1)
    tf = torch.maximum(t0, t1)
    inside = (origins >= lo) & (origins <= hi)
    big = torch.finfo(dirs.dtype).max
    tn = torch.where(zero, torch.where(inside, torch.full_like(tn, -big), torch.full_like(tn, big)), tn)
    tf = torch.where(zero, torch.where(inside, torch.full_like(tf, big), torch.full_like(tf, -big)), tf)
    t_min = tn.amax(dim=-1).clamp(min=near)
    t_max = tf.amin(dim=-1).clamp(max=far)
    hit = t_max > t_min
    t_max = torch.where(hit, t_max, t_min)
    return t_min, t_max, hit


def ndc_rays(
    origins: Float[Tensor, "r 3"],
    dirs: Float[Tensor, "r 3"],
    width: float,
    height: float,
    focal: float,
    near: float = 1.0,
) -> tuple[Float[Tensor, "r 3"], Float[Tensor, "r 3"]]:
    """Warp rays of a forward-facing capture into normalised device coordinates (Mildenhall et al., NeRF App. C).

    The world must be camera-aligned (the cameras look down -z after LLFF recentring). Each origin is first moved
    to the near plane z = -near, then

        o' = (-(2f/W) o_x/o_z, -(2f/H) o_y/o_z, 1 + 2 near / o_z)
        d' = (-(2f/W)(d_x/d_z - o_x/o_z), -(2f/H)(d_y/d_z - o_y/o_z), -2 near / o_z)

    so that t in [0, 1] along d' spans depth from the near plane to infinity (z_ndc from -1 to 1). The NDC
    direction is left unnormalised, as NeRF, TensoRF and HexPlane do, so t in [0, 1] is the whole frustum.

    Rays parallel to the image plane (d_z = 0) never reach the near plane; their direction z is clamped to a tiny
    negative value so the output stays finite (they map far outside the NDC cube and get no samples).
    """
    dz = torch.where(dirs[:, 2].abs() < 1e-9, torch.full_like(dirs[:, 2], -1e-9), dirs[:, 2])
    t = -(near + origins[:, 2]) / dz
    o = origins + t[:, None] * dirs
    oz = o[:, 2]
    oz = torch.where(oz.abs() < 1e-9, torch.full_like(oz, -1e-9), oz)
    o0 = -1.0 / (width / (2.0 * focal)) * o[:, 0] / oz
    o1 = -1.0 / (height / (2.0 * focal)) * o[:, 1] / oz
    o2 = 1.0 + 2.0 * near / oz
    d0 = -1.0 / (width / (2.0 * focal)) * (dirs[:, 0] / dz - o[:, 0] / oz)
    d1 = -1.0 / (height / (2.0 * focal)) * (dirs[:, 1] / dz - o[:, 1] / oz)
    d2 = -2.0 * near / oz
    return torch.stack([o0, o1, o2], -1), torch.stack([d0, d1, d2], -1)
