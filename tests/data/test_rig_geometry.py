"""Video rig geometry: for every rig shape, in whatever ray space the data chooses, the rays of all training cameras
through one visible scene point meet at that point inside the scene box and the sampled ray interval, and the test
camera's content (between its depth bounds) lies inside the box; and the hierarchical sampler starts with IST on the
wide rig only.

The rigs are built here (tiny videos, poses_bounds.npy written from the camera layouts): the 6-camera planar rigs of
the shared kitchen and studio scenes (5 training cameras, world space), a Neural 3D Video-like arc of 19 cameras
(18 training cameras, NDC as in the papers) and a sparse wide arc of 6 (5 training cameras, world space).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.data.datamanager import DataManagerConfig, make_rays, plan_rays
from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig
from darenerf_plugin.errors import DataError
from darenerf_plugin.kernels.rays import ray_box_intersect

W, H, FOCAL = 32, 24, 31.1  # kitchen / studio's 35 mm lens on a 36 mm sensor, at 32 pixels wide


def look_at(centre: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenGL camera-to-world (3, 4) at ``centre`` looking at ``target`` (Blender world, +z up)."""
    fwd = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(fwd, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return np.stack([x, y, -fwd, centre], axis=1)


def planar_rig(offsets, y: float, target) -> np.ndarray:
    """Cameras on the plane y = const at world (x, z) offsets, all looking at ``target`` (the shared scenes'
    meta.json describe their rigs this way)."""
    return np.stack([look_at(np.array([dx, y, dz]), np.asarray(target, float)) for dx, dz in offsets])


def arc_rig(n: int, radius: float, degrees: float, target) -> np.ndarray:
    """n cameras on a horizontal arc around ``target`` (a Neural 3D Video-like rig)."""
    target = np.asarray(target, float)
    ang = np.radians(np.linspace(-degrees / 2, degrees / 2, n))
    # the centre camera first: cam00 is the test camera
    ang = ang[np.argsort(np.abs(ang), kind="stable")]
    return np.stack([look_at(target + radius * np.array([np.sin(a), -np.cos(a), 0.1 * np.cos(3 * a)]), target)
                     for a in ang])


def content_points(box_min, box_max, wall_y: float, n: int = 9) -> np.ndarray:
    """Points of a scene: the surface of an object box, a back wall at y = wall_y and a floor under the box."""
    lo, hi = np.asarray(box_min, float), np.asarray(box_max, float)
    g = np.linspace(0, 1, n)
    pts = []
    for axis in range(3):
        for side in (lo[axis], hi[axis]):
            a, b = [i for i in range(3) if i != axis]
            uu, vv = np.meshgrid(g, g)
            p = np.zeros((n * n, 3))
            p[:, axis] = side
            p[:, a] = lo[a] + uu.ravel() * (hi[a] - lo[a])
            p[:, b] = lo[b] + vv.ravel() * (hi[b] - lo[b])
            pts.append(p)
    span = 2.5 * (hi - lo)
    uu, vv = np.meshgrid(np.linspace(-1, 1, n), np.linspace(0, 1, n))
    pts.append(np.stack([uu.ravel() * span[0], np.full(n * n, wall_y), lo[2] + vv.ravel() * span[2]], -1))  # wall
    floor_y = np.linspace(lo[1] - 1.5, wall_y, n)
    pts.append(np.stack([uu.ravel() * span[0], np.repeat(floor_y, n)[: n * n], np.full(n * n, lo[2])], -1))
    return np.concatenate(pts)


def project(c2w: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) and z-depth of world points in a camera (pixel centres at +0.5)."""
    xc = (pts - c2w[:, 3]) @ c2w[:, :3]
    depth = -xc[:, 2]
    u = W / 2 + FOCAL * xc[:, 0] / depth
    v = H / 2 - FOCAL * xc[:, 1] / depth
    return u, v, depth


def visible(u, v, depth, margin: float = 0.5) -> np.ndarray:
    return (depth > 0) & (u > margin) & (u < W - margin) & (v > margin) & (v < H - margin)


def write_rig(root: Path, c2w: np.ndarray, pts: np.ndarray) -> None:
    """camNN.mp4 (2 frames of W x H) and poses_bounds.npy with near/far the 0.1 / 99.9 % depth percentiles of the
    content points each camera sees (LLFF imgs2poses)."""
    import imageio.v3 as iio

    root.mkdir(parents=True)
    iio.imwrite(root / "cam00.mp4", np.full((2, H, W, 3), 128, np.uint8), plugin="pyav", codec="libx264", fps=30)
    rows = []
    for i, m in enumerate(c2w):
        if i:  # the geometry is what is tested: every camera may show the same frames
            shutil.copyfile(root / "cam00.mp4", root / f"cam{i:02d}.mp4")
        u, v, z = project(m, pts)
        z = z[visible(u, v, z)]
        llff = np.stack([-m[:, 1], m[:, 0], m[:, 2], m[:, 3], np.array([H, W, FOCAL])], axis=1)
        rows.append(np.concatenate([llff.reshape(-1), [np.percentile(z, 0.1), np.percentile(z, 99.9)]]))
    np.save(root / "poses_bounds.npy", np.array(rows))


KITCHEN_BOX = ((-1.68, -0.32, -1.03), (1.67, 2.10, 0.49))
STUDIO_BOX = ((-1.59, 0.10, -0.80), (1.48, 2.00, 0.91))
RIGS = {
    # meta.json of the shared scenes: planar rigs at y = -3.6, offsets in world x / z, looking at a point
    "kitchen": (planar_rig([[0, 0], [0.0, 0.35], [-0.333, 0.108], [-0.206, -0.283], [0.206, -0.283],
                            [0.333, 0.108]], -3.6, [0.0, 2.0, -0.5]), KITCHEN_BOX, 2.6, False),
    "studio": (planar_rig([[0, 0.05], [-0.4, 0.3], [0.4, 0.3], [-0.4, -0.2], [0.4, -0.2], [0.0, 0.5]], -3.6,
                          [0.0, 2.0, -0.45]), STUDIO_BOX, 2.6, False),
    # a Neural 3D Video-like rig: 19 cameras on a 60-degree arc, 4 units from the scene
    "arc19": (arc_rig(19, 4.0, 60.0, [0.0, 1.0, 0.0]), ((-1.0, 0.0, -0.8), (1.0, 2.0, 0.8)), 3.0, True),
    # a sparse wide rig: 6 cameras on a 120-degree arc (5 training cameras 24 degrees apart around the target)
    "arc6w": (arc_rig(6, 4.0, 120.0, [0.0, 1.0, 0.0]), ((-1.0, 0.0, -0.8), (1.0, 2.0, 0.8)), 3.0, False),
}
# the rigs whose training cameras stand far enough apart for the hierarchical sampler to start with IST
WIDE_RIGS = {"arc6w"}


@pytest.fixture(scope="module", params=sorted(RIGS))
def rig_scene(request, tmp_path_factory):
    c2w, box, wall_y, ndc = RIGS[request.param]
    pts = content_points(*box, wall_y=wall_y)
    root = tmp_path_factory.mktemp(request.param) / "scene"
    write_rig(root, c2w, pts)
    parser = PlenopticDataParserConfig(data=root, cache_root=root.parent / "cache").setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    plan = plan_rays(DataManagerConfig(), train)
    return request.param, c2w, pts, train, test, plan, ndc


def _ray(data, plan, img: int, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
    # make_rays goes through pixel centres (col + 0.5, row + 0.5): pass the coordinate minus 0.5
    o, d, _ = make_rays(data, plan, torch.tensor([img]), torch.tensor([v - 0.5], dtype=torch.float64),
                        torch.tensor([u - 0.5], dtype=torch.float64), torch.device("cpu"))
    return o[0].double().numpy(), d[0].double().numpy()


def test_the_rig_gets_the_ray_space_of_its_camera_count(rig_scene):
    name, c2w, pts, train, test, plan, ndc = rig_scene
    assert plan.ndc is ndc, name


def test_rays_of_a_visible_point_meet_inside_the_box(rig_scene):
    name, c2w, pts, train, test, plan, _ = rig_scene
    frames = train.images.frames_per_camera
    box = torch.tensor(plan.box, dtype=torch.float64)
    u0, v0, z0 = project(c2w[0], pts)
    seen = np.nonzero(visible(u0, v0, z0))[0]
    assert len(seen) > 50, name
    checked = 0
    stride = max(1, len(seen) * (len(c2w) - 1) // 120)  # about 120 point / camera pairs per rig
    for cam in range(1, len(c2w)):
        u, v, z = project(c2w[cam], pts[seen])
        for k in np.nonzero(visible(u, v, z))[0][cam % stride::stride]:
            p = seen[k]
            o1, d1 = _ray(test, plan, 0, u0[p], v0[p])
            o2, d2 = _ray(train, plan, (cam - 1) * frames, u[k], v[k])
            # closest points of the two rays: o1 + s d1 = o2 + r d2 in the least-squares sense
            (s, r), *_ = np.linalg.lstsq(np.stack([d1, -d2], 1), o2 - o1, rcond=None)
            x1, x2 = o1 + s * d1, o2 + r * d2
            scale = float(np.abs(box.numpy()).max())
            assert np.linalg.norm(x1 - x2) < 1e-4 * scale, (name, cam, p)
            # the meeting point is inside the box and inside both rays' sampled intervals
            assert bool(((torch.from_numpy(x1) >= box[0] - 1e-6) & (torch.from_numpy(x1) <= box[1] + 1e-6)).all()), \
                (name, cam, p, x1, plan.box)
            for o, d, t in ((o1, d1, s), (o2, d2, r)):
                tmin, tmax, hit = ray_box_intersect(torch.from_numpy(o)[None], torch.from_numpy(d)[None], box,
                                                    plan.near, plan.far)
                assert bool(hit[0]) and float(tmin[0]) - 1e-6 <= t <= float(tmax[0]) + 1e-6, (name, cam, p, t)
            checked += 1
    assert checked > 20, name


def test_test_camera_content_lies_inside_the_box(rig_scene):
    """Every test pixel's ray covers the test camera's whole depth range [near, far] inside the box."""
    name, c2w, pts, train, test, plan, _ = rig_scene
    rows = torch.arange(H).repeat_interleave(W)
    cols = torch.arange(W).repeat(H)
    o, d, _ = make_rays(test, plan, torch.zeros(H * W, dtype=torch.long), rows, cols, torch.device("cpu"))
    tmin, tmax, hit = ray_box_intersect(o.double(), d.double(), torch.tensor(plan.box, dtype=torch.float64),
                                        plan.near, plan.far)
    assert bool(hit.all()), name
    u, v, z = project(c2w[0], pts)
    vis = visible(u, v, z)
    near, far = np.percentile(z[vis], 0.1), np.percentile(z[vis], 99.9)
    # the ray parameter of z-depths near and far on each test ray, in the plan's ray space
    m = test.cameras.c2w[0].double().numpy()
    o_w, d_w = (torch.from_numpy(np.broadcast_to(m[:, 3], (H * W, 3)).copy()),
                torch.einsum("ij,rj->ri", torch.from_numpy(m[:, :3]),
                             torch.stack([(cols + 0.5 - W / 2) / FOCAL, -(rows + 0.5 - H / 2) / FOCAL,
                                          -torch.ones(H * W)], -1).double()))
    norm_scale = float(train.metadata["scale"])
    for depth in (near, far):
        # the points at that z-depth (the parser scaled the world by norm_scale), in the plan's ray space
        x = o_w + depth * norm_scale * d_w
        if plan.ndc:
            f = float(test.ndc_focal)
            x = torch.stack([-2 * f / W * x[:, 0] / x[:, 2], -2 * f / H * x[:, 1] / x[:, 2], 1 + 2 / x[:, 2]], -1)
        t = ((x - o.double()) * d.double()).sum(-1) / (d.double() ** 2).sum(-1)
        assert bool((t >= tmin - 1e-4).all() & (t <= tmax + 1e-4).all()), (name, depth)


def test_world_depth_range_scales_only_the_far_bound():
    from darenerf_plugin.data.poses import world_depth_range

    bounds = np.array([[2.0, 5.0], [1.5, 6.0]])
    assert world_depth_range(bounds) == pytest.approx((1.35, 6.0))
    assert world_depth_range(bounds, 1.25) == pytest.approx((1.35, 7.5))


def test_world_far_scale_puts_the_farthest_surface_inside_the_box(tmp_path):
    """At world_far_scale 1 the back wall (the farthest content, the 99.9 % depth bound) lies on the box's far face;
    at the default 1.1 it lies inside, a margin of a tenth of its depth behind it, and at 1.2 a fifth."""
    c2w, box, wall_y, _ = RIGS["kitchen"]
    pts = content_points(*box, wall_y=wall_y)
    root = tmp_path / "scene"
    write_rig(root, c2w, pts)
    out = {}
    for scale in (1.0, None, 1.2):
        extra = {} if scale is None else {"world_far_scale": scale}
        parser = PlenopticDataParserConfig(data=root, cache_root=tmp_path / "cache", **extra).setup()
        train = parser.get_outputs("train")
        out[scale] = (train.scene_box.double().numpy(), train.far, train.cameras.c2w[0].double().numpy(),
                      float(train.metadata["scale"]), train.metadata["world_box"])
    (b1, far1, m, norm, note1), (b2, far2, _, _, _) = out[1.0], out[1.2]
    bd, fard, _, _, noted = out[None]
    assert far2 == pytest.approx(1.2 * far1) and fard == pytest.approx(1.1 * far1)
    assert (b2[0] <= b1[0] + 1e-9).all() and (b2[1] >= b1[1] - 1e-9).all()  # the box only grows
    # the recentred cameras look along world -z: the far face's depth from a training camera, against the wall's
    # (the largest 99.9 % depth bound, in the parser's normalised units)
    bounds_far = float(np.load(root / "poses_bounds.npy")[:, -1].max())
    wall_depth = norm * bounds_far
    face1, face2, faced = m[2, 3] - b1[0, 2], m[2, 3] - b2[0, 2], m[2, 3] - bd[0, 2]
    assert face1 == pytest.approx(wall_depth, rel=0.05)  # on the wall (the tilted frusta reach a little beyond)
    assert face2 == pytest.approx(1.2 * face1, rel=0.01) and face2 > 1.15 * wall_depth
    assert faced == pytest.approx(1.1 * face1, rel=0.01) and faced > 1.05 * wall_depth
    # components.json says which: on the far face at 1, inside at the default
    assert "far 1 x" in note1[1] and "on its far face" in note1[1]
    assert "far 1.1 x" in noted[1] and "inside it" in noted[1]
    with pytest.raises(DataError, match="world_far_scale"):
        PlenopticDataParserConfig(data=root, world_far_scale=0.9).setup()


def test_only_the_wide_rig_starts_with_ist(rig_scene):
    """The sampler's rig rule on each rig geometry: the planar rigs and the 19-camera arc keep DyNeRF's stages
    (ISG first), the sparse wide arc draws by IST from the first step; None keeps the stages everywhere."""
    from darenerf_plugin.data.importance import HierarchicalSamplerConfig
    from darenerf_plugin.data.samplers import SamplerContext

    name, *_ = rig_scene
    train = rig_scene[3]
    sampler = HierarchicalSamplerConfig(keyframe_every=1).setup(data=train, context=SamplerContext(1000))
    wide = name in WIDE_RIGS
    assert sampler.wide_rig is wide, (name, sampler.spacing)
    # 24-degree steps on the arc of 6 seen from beyond its look-at point (the depth bounds' midpoints lie past it),
    # 60 / 18 = 3.3 on the arc of 19, a 0.35-0.45 baseline at 4-5 units' depth on the planar rigs
    assert sampler.spacing > 14 if wide else sampler.spacing < 8, (name, sampler.spacing)
    assert [sampler.stage(s) for s in (0, 99, 100, 599, 600)] == ([2] * 5 if wide else [0, 0, 1, 1, 2]), name
    # components.json: the stages drawn as the choice, the spacing and the rule as the reason
    assert ("ISG" in sampler.describe()) is not wide
    assert ("IST from the first step" in sampler.reason()) is wide
    assert f"training cameras {sampler.spacing:.1f} degrees apart" in sampler.reason()
    kept = HierarchicalSamplerConfig(wide_rig_degrees=None).setup(data=train, context=SamplerContext(1000))
    assert [kept.stage(s) for s in (0, 100, 600)] == [0, 1, 2] and not kept.wide_rig
    assert "on every rig (wide_rig_degrees None)" in kept.reason()
