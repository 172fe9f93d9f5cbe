"""Plenoptic video parser and its frame cache: small H.264 videos written in tmp_path, and the kitchen scene."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import darenerf_plugin.data.video_cache as vc
from darenerf_plugin.data import poses as P
from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig, detect
from darenerf_plugin.errors import DataError

W, H, T = 32, 24, 8


def write_video(path: Path, frames: np.ndarray, fps: int = 30) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, frames, plugin="pyav", codec="libx264", fps=fps)


def clip(seed: int, n: int = T) -> np.ndarray:
    """A moving gradient with a bright square: smooth enough for H.264 at 32 x 24."""
    yy, xx = np.mgrid[0:H, 0:W]
    out = []
    for t in range(n):
        img = np.stack([(xx * 8 + t * 10 + seed * 40) % 256, (yy * 10 + seed * 20) % 256,
                        np.full_like(xx, 60 + 20 * seed)], -1)
        img[4:10, 4 + t: 10 + t] = 250
        out.append(img)
    return np.array(out, np.uint8)


def rig_rows(n: int) -> np.ndarray:
    """poses_bounds rows for n forward-facing cameras on a line (LLFF columns [down, right, back]), hwf = [H, W, 30],
    bounds (2 + i/10, 8)."""
    rows = []
    for i in range(n):
        c2w = np.concatenate([np.eye(3), np.array([[0.2 * i - 0.3], [0.0], [0.05 * i]])], axis=1)
        mat = np.stack([-c2w[:, 1], c2w[:, 0], c2w[:, 2], c2w[:, 3], np.array([H, W, 30.0])], axis=1)
        rows.append(np.concatenate([mat.reshape(-1), [2.0 + i / 10, 8.0]]))
    return np.array(rows)


@pytest.fixture(scope="module")
def video_master(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """cam00, cam01, cam03, cam04 (an id gap, as in Neural 3D Video), 8 frames of 32 x 24 each (written once)."""
    root = tmp_path_factory.mktemp("video_master")
    for k, name in enumerate(["cam00", "cam01", "cam03", "cam04"]):
        write_video(root / f"{name}.mp4", clip(k))
    np.save(root / "poses_bounds.npy", rig_rows(4))
    (root / "notes.txt").write_text("not a video")
    return root


@pytest.fixture
def video_scene(video_master: Path, tmp_path: Path) -> Path:
    """A private copy of the master scene (tests modify it)."""
    import shutil

    return Path(shutil.copytree(video_master, tmp_path / "video"))


def config(root: Path, tmp_path: Path, **kw) -> PlenopticDataParserConfig:
    return PlenopticDataParserConfig(data=root, cache_root=tmp_path / "cache", **kw)


def decoded(path: Path) -> np.ndarray:
    """Reference frames decoded with PyAV directly (RGB24, as imageio's pyav plugin converts them)."""
    import av

    with av.open(str(path)) as container:
        return np.array([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def test_counts_times_split_and_size(video_scene, tmp_path):
    parser = config(video_scene, tmp_path).setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    assert len(train.images) == 3 * T and train.images.hw == (H, W) and train.family == "plenoptic"
    assert train.image_names[:2] == ["cam01/0000", "cam01/0001"] and train.image_names[-1] == "cam04/0007"
    assert test.image_names == [f"cam00/{t:04d}" for t in range(T)]
    torch.testing.assert_close(test.cameras.times, torch.arange(T) / (T - 1.0))
    assert float(train.cameras.times.min()) == 0.0 and float(train.cameras.times.max()) == 1.0
    assert train.num_times == T and train.dynamic and train.forward_facing and not train.has_alpha
    torch.testing.assert_close(train.ndc_box, torch.tensor([[-2.5, -2.0, -1.0], [2.5, 2.0, 1.0]]))
    torch.testing.assert_close(train.cameras.fx, torch.full((3 * T,), 30.0))
    torch.testing.assert_close(train.cameras.cx, torch.full((3 * T,), 16.0))


def test_rows_follow_videos_by_name_and_drop_by_name(video_scene, tmp_path):
    rows = rig_rows(4)
    raw_c2w, _, raw_bounds = P.parse_poses_bounds(rows)
    out = config(video_scene, tmp_path, drop_cameras=("cam03",)).setup().get_outputs("train")
    assert out.metadata["cameras"] == ["cam00", "cam01", "cam04"] and out.metadata["dropped"] == ["cam03"]
    assert out.image_names[T] == "cam04/0000"
    # cam04 keeps its own row (row 3), not the row at its new position
    np.testing.assert_allclose(out.metadata["raw_bounds"], raw_bounds[[0, 1, 3]])
    t = np.asarray(out.metadata["transform"])
    centre = t[:3, :3] @ raw_c2w[3, :, 3] + t[:3, 3]
    np.testing.assert_allclose(out.cameras.c2w[T, :, 3].numpy(), centre, atol=1e-6)
    with pytest.raises(DataError, match=r"\[drop_cameras\].*no video named cam13\.mp4"):
        config(video_scene, tmp_path, drop_cameras=("cam13",)).setup().get_outputs("train")
    with pytest.raises(DataError, match=r"\[test_cameras\]"):
        config(video_scene, tmp_path, test_cameras=("cam02",)).setup().get_outputs("train")


def test_cache_matches_decoder_and_gather(video_scene, tmp_path):
    out = config(video_scene, tmp_path).setup().get_outputs("train")
    out.images.load_all()
    ref = decoded(video_scene / "cam03.mp4")
    img = np.array([T + 2, T + 5, 0])  # cam03 frames 2 and 5, cam01 frame 0
    rows, cols = np.array([3, 20, 0]), np.array([7, 31, 0])
    expected = np.stack([ref[2, 3, 7], ref[5, 20, 31], decoded(video_scene / "cam01.mp4")[0, 0, 0]])
    np.testing.assert_array_equal(out.images.gather(img, rows, cols), expected)
    np.testing.assert_array_equal(out.images.image(T + 5), ref[5])
    cache = Path(out.metadata["frame_caches"][1])
    assert cache.parent.parent == tmp_path / "cache" and not str(cache).startswith(str(video_scene))
    assert isinstance(np.load(cache, mmap_mode="r"), np.memmap)
    assert json.loads(cache.with_suffix(".json").read_text())["factor"] == 1


def test_second_run_reuses_the_cache_without_decoding(video_scene, tmp_path, monkeypatch):
    out = config(video_scene, tmp_path).setup().get_outputs("train")
    out.images.load_all()
    first = out.images.image(9).copy()

    def refuse(*args, **kwargs):
        raise AssertionError("decoded although the cache is complete")

    monkeypatch.setattr(vc, "decode_frames", refuse)
    again = config(video_scene, tmp_path).setup().get_outputs("train")
    again.images.load_all()
    np.testing.assert_array_equal(again.images.image(9), first)
    # another factor or frame range is another cache entry (and would decode)
    with pytest.raises(AssertionError, match="decoded"):
        config(video_scene, tmp_path, downscale=2).setup().get_outputs("train").images.load_all()
    with pytest.raises(AssertionError, match="decoded"):
        config(video_scene, tmp_path, max_frames=4).setup().get_outputs("train").images.load_all()


def test_source_change_invalidates_the_cache(video_scene, tmp_path):
    out = config(video_scene, tmp_path).setup().get_outputs("test")
    out.images.load_all()
    write_video(video_scene / "cam00.mp4", clip(7))
    again = config(video_scene, tmp_path).setup().get_outputs("test")
    assert again.metadata["frame_caches"] != out.metadata["frame_caches"]
    np.testing.assert_array_equal(again.images.image(3), decoded(video_scene / "cam00.mp4")[3])


def test_killed_build_leaves_no_reusable_cache(video_scene, tmp_path, monkeypatch):
    real = vc.decode_frames

    def dies_after_three(path, start, count):
        for k, frame in enumerate(real(path, start, count)):
            if k == 3:
                raise KeyboardInterrupt  # a build interrupted half way
            yield frame

    monkeypatch.setattr(vc, "decode_frames", dies_after_three)
    out = config(video_scene, tmp_path).setup().get_outputs("test")
    with pytest.raises(KeyboardInterrupt):
        out.images.load_all()
    cache = Path(out.metadata["frame_caches"][0])
    assert not cache.exists() and not list(cache.parent.glob("*.tmp"))
    monkeypatch.setattr(vc, "decode_frames", real)
    again = config(video_scene, tmp_path).setup().get_outputs("test")
    np.testing.assert_array_equal(again.images.image(7), decoded(video_scene / "cam00.mp4")[7])


def test_truncated_cache_file_is_rebuilt(video_scene, tmp_path):
    out = config(video_scene, tmp_path).setup().get_outputs("test")
    out.images.load_all()
    cache = Path(out.metadata["frame_caches"][0])
    cache.write_bytes(cache.read_bytes()[:500])
    again = config(video_scene, tmp_path).setup().get_outputs("test")
    np.testing.assert_array_equal(again.images.image(7), decoded(video_scene / "cam00.mp4")[7])


def test_downscale_and_frame_range(video_scene, tmp_path):
    out = config(video_scene, tmp_path, downscale=2, frame_start=2, max_frames=4).setup().get_outputs("train")
    assert out.images.hw == (12, 16) and len(out.images) == 3 * 4
    assert out.image_names[:4] == ["cam01/0002", "cam01/0003", "cam01/0004", "cam01/0005"]
    torch.testing.assert_close(out.cameras.times[:4], torch.tensor([0.0, 1 / 3, 2 / 3, 1.0]))
    torch.testing.assert_close(out.cameras.fx[:1], torch.tensor([15.0]))
    ref = decoded(video_scene / "cam01.mp4")[3].astype(np.float32)
    box = np.clip(ref.reshape(12, 2, 16, 2, 3).mean(axis=(1, 3)) + 0.5, 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(out.images.image(1), box)


def test_auto_downscale_follows_the_width_bound(video_scene, tmp_path):
    assert config(video_scene, tmp_path).setup().get_outputs("train").metadata["factor"] == 1
    out = config(video_scene, tmp_path, auto_max_width=16).setup().get_outputs("train")
    assert out.metadata["factor"] == 2 and out.images.hw == (12, 16)
    out = config(video_scene, tmp_path, auto_max_width=15).setup().get_outputs("train")
    assert out.metadata["factor"] == 3 and out.images.hw == (8, 10)


def test_scene_info_decodes_nothing(video_scene, tmp_path, monkeypatch):
    monkeypatch.setattr(vc, "decode_frames", lambda *a, **k: (_ for _ in ()).throw(AssertionError("decoded")))
    info = config(video_scene, tmp_path).setup().scene_info()
    assert info.family == "plenoptic" and info.num_times == T and info.num_train_images == 3 * T
    assert info.image_hw == (H, W) and info.dynamic and info.forward_facing
    assert not (tmp_path / "cache").exists()


def test_default_cache_root_is_outside_the_data(monkeypatch, tmp_path, video_scene):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert vc.default_cache_root() == tmp_path / "xdg" / "darenerf"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert vc.default_cache_root() == Path.home() / ".cache" / "darenerf"
    with pytest.raises(DataError, match=r"\[cache_root\].*outside the dataset folder"):
        PlenopticDataParserConfig(data=video_scene, cache_root=video_scene / "cache").setup().get_outputs("train")


# ------------------------------------------------------------------------------------------------ bad layouts
def test_video_with_fewer_frames_than_its_siblings(video_scene, tmp_path):
    write_video(video_scene / "cam03.mp4", clip(2, n=6))
    with pytest.raises(DataError) as exc:
        config(video_scene, tmp_path).setup().get_outputs("train")
    msg = str(exc.value)
    assert "cam03.mp4 [frame 6]" in msg and "has 6 frames" in msg and "8" in msg and "\n" not in msg
    # using only the first 6 frames everywhere is fine
    assert len(config(video_scene, tmp_path, max_frames=6).setup().get_outputs("train").images) == 18


def test_a_camera_at_another_frame_rate_is_warned_of(video_scene, tmp_path):
    """Frames are matched by index: a camera recorded at half the rate pairs other moments with the same times."""
    from darenerf_plugin.errors import RunWarning

    assert vc.probe_video(video_scene / "cam00.mp4").fps == pytest.approx(30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunWarning)
        config(video_scene, tmp_path).setup().get_outputs("train")  # one rate: nothing to say
    write_video(video_scene / "cam03.mp4", clip(2), fps=15)
    with pytest.warns(RunWarning, match=r"cam03.mp4: 15 fps but cam00.mp4 has 30; frames are matched by index"):
        config(video_scene, tmp_path).setup().get_outputs("train")


def test_a_shorter_camera_is_named_with_the_frame_count_every_camera_has(video_scene, tmp_path):
    """Frame i of every camera is one moment: a camera with fewer frames than the run needs is refused by name, and
    the error gives the --dataparser.max-frames that takes the frames every camera has (which then loads)."""
    write_video(video_scene / "cam03.mp4", clip(2, n=5))
    with pytest.raises(DataError) as exc:
        config(video_scene, tmp_path).setup().get_outputs("train")
    assert str(exc.value) == (f"{video_scene / 'cam03.mp4'} [frame 5]: video has 5 frames but cam00.mp4 has 8; "
                              "frames 0..7 are needed (--dataparser.max-frames 5 uses the 5 that every camera has)")
    assert len(config(video_scene, tmp_path, max_frames=5).setup().get_outputs("test").images) == 5


def test_unreadable_video(video_scene, tmp_path):
    (video_scene / "cam01.mp4").write_bytes(b"\x00garbage" * 64)
    with pytest.raises(DataError) as exc:
        config(video_scene, tmp_path).setup().get_outputs("train")
    assert "cam01.mp4 [video]" in str(exc.value) and "not a readable video" in str(exc.value)


def test_stream_shorter_than_its_header(video_scene, tmp_path, monkeypatch):
    """A stream that ends before its header's frame count fails at the build, naming the file and frame."""
    import darenerf_plugin.data_parsers.plenoptic as plen

    monkeypatch.setattr(plen, "probe_video", lambda p: vc.VideoInfo(p, 10, W, H))  # the header claims 10
    out = config(video_scene, tmp_path, max_frames=10).setup().get_outputs("test")
    with pytest.raises(DataError) as exc:
        out.images.load_all()
    assert "cam00.mp4 [frame 8]" in str(exc.value) and "ends after 8 frames" in str(exc.value)
    assert not Path(out.metadata["frame_caches"][0]).exists()


def test_poses_bounds_rows_must_match_the_videos(video_scene, tmp_path):
    np.save(video_scene / "poses_bounds.npy", rig_rows(3))
    with pytest.raises(DataError) as exc:
        config(video_scene, tmp_path).setup().get_outputs("train")
    assert "poses_bounds.npy [rows]" in str(exc.value) and "3 rows" in str(exc.value)
    np.save(video_scene / "poses_bounds.npy", rig_rows(4)[:, :16])
    with pytest.raises(DataError, match=r"poses_bounds.npy \[shape\]"):
        config(video_scene, tmp_path).setup().get_outputs("train")


def test_hwf_that_does_not_match_the_videos_is_named_by_its_row(video_scene, tmp_path):
    rows = rig_rows(4)
    rows[2, 9] = 1e308  # W of row 2
    np.save(video_scene / "poses_bounds.npy", rows)
    with pytest.raises(DataError) as exc:
        config(video_scene, tmp_path).setup().get_outputs("train")
    assert str(exc.value) == (f"{video_scene / 'poses_bounds.npy'} [row 2 hwf]: H x W 24x1e+308 does not match the "
                              f"videos' aspect (24x32)")


def test_near_bound_too_small_to_scale_is_named_by_its_row(video_scene, tmp_path):
    """NeRF's bd_factor scaling (1 / (near * 0.75)) of a near bound of 1e-300 would carry the cameras past
    float32's range: refused naming the row, before any norm overflows."""
    import warnings

    rows = rig_rows(4)
    rows[2, 15] = 1e-300
    np.save(video_scene / "poses_bounds.npy", rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(DataError, match=r"poses_bounds.npy \[row 2 near\]: near bound 1e-300 is too small for "
                                            r"the scene's extent 8 "):
            config(video_scene, tmp_path).setup().get_outputs("train")


def test_no_videos_and_paths_leaving_the_folder(tmp_path):
    root = tmp_path / "empty"
    root.mkdir()
    with pytest.raises(DataError, match=r"\[videos\]"):
        config(root, tmp_path).setup().get_outputs("train")
    write_video(root / "cam00.mp4", clip(0))
    write_video(root / "cam01.mp4", clip(1))
    with pytest.raises(DataError, match=r"\[poses_bounds_file\].*leaves the dataset folder"):
        config(root, tmp_path, poses_bounds_file="../poses_bounds.npy").setup().get_outputs("train")


def test_detection(video_scene, tmp_path):
    assert detect(video_scene)
    (video_scene / "poses_bounds.npy").unlink()
    assert not detect(video_scene)


# ------------------------------------------------------------------------------------------------ kitchen (shared)
@pytest.mark.parametrize("scene", ["kitchen", "studio"])
def test_shared_video_scene(shared_data, tmp_path, scene):
    root = shared_data / "plenoptic" / scene
    parser = config(root, tmp_path).setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    assert train.metadata["cameras"] == [f"cam{i:02d}" for i in range(6)]
    assert len(train.images) == 5 * 30 and len(test.images) == 30 and train.images.hw == (96, 128)
    assert test.image_names[0] == "cam00/0000" and train.image_names[0] == "cam01/0000"
    torch.testing.assert_close(test.cameras.times[[0, 29]], torch.tensor([0.0, 1.0]))
    gt = json.loads((root / "gt_cameras.json").read_text())
    assert float(train.cameras.fx[0]) == pytest.approx(gt["fx"], rel=1e-6)
    # poses_bounds come from the true cameras: ours equal them through the reported similarity exactly
    truth = np.array([f["c2w_blender_opengl"] for f in gt["frames"]])[:, :3]
    t = np.asarray(train.metadata["transform"])
    centres = truth[:, :, 3] @ t[:3, :3].T + t[:3, 3]
    rots = np.einsum("ij,njk->nik", t[:3, :3] / train.metadata["scale"], truth[:, :, :3])
    np.testing.assert_allclose(test.cameras.c2w[0].numpy(), np.concatenate([rots[0], centres[0, :, None]], 1),
                               atol=1e-5)
    np.testing.assert_allclose(train.cameras.c2w[30 * 4].numpy(), np.concatenate([rots[5], centres[5, :, None]], 1),
                               atol=1e-5)
    test.images.load_all()
    np.testing.assert_array_equal(test.images.image(17), decoded(root / "cam00.mp4")[17])
    # the scene's content (the renderer's bounding box of its objects) lies inside the world-space scene box
    bbox = np.array(json.loads((root / "meta.json").read_text())["scene_content_bbox_world"])
    corners = np.array([[bbox[i, 0], bbox[j, 1], bbox[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    inside = corners @ t[:3, :3].T + t[:3, 3]
    box = train.scene_box.double().numpy()
    assert (inside >= box[0]).all() and (inside <= box[1]).all()


def test_kitchen_ndc_rays_of_one_point_meet(shared_data, tmp_path):
    """A world point seen by cam00 and by each training camera (projected with the true cameras): the two pixels'
    NDC rays meet there, so the NDC warp is consistent across the rig (kitchen trains in world space by default,
    because it has too few cameras, not because of its geometry)."""
    from darenerf_plugin.data.datamanager import DataManagerConfig, make_rays, plan_rays

    root = shared_data / "plenoptic" / "kitchen"
    parser = config(root, tmp_path).setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    plan = plan_rays(DataManagerConfig(ndc="on"), train)
    gt = json.loads((root / "gt_cameras.json").read_text())
    f, cx, cy = gt["fx"], gt["cx"], gt["cy"]
    cams = {fr["file"][:5]: np.array(fr["c2w_blender_opengl"]) for fr in gt["frames"]}

    def ray(data, img: int, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
        # make_rays goes through pixel centres (col + 0.5, row + 0.5)
        o, d, _ = make_rays(data, plan, torch.tensor([img]), torch.tensor([v - 0.5]), torch.tensor([u - 0.5]),
                            torch.device("cpu"))
        return o[0].double().numpy(), d[0].double().numpy()

    for cam in range(1, 6):
        for u, v, depth in [(30.5, 20.5, 4.0), (100.5, 70.5, 3.0), (64.0, 48.0, 6.0)]:
            m = cams["cam00"]
            x = m[:3, 3] + m[:3, :3] @ np.array([(u - cx) / f, -(v - cy) / f, -1.0]) * depth
            mk = cams[f"cam{cam:02d}"]
            xc = mk[:3, :3].T @ (x - mk[:3, 3])
            u2, v2 = cx + f * xc[0] / -xc[2], cy - f * xc[1] / -xc[2]
            o1, d1 = ray(test, 0, u, v)
            o2, d2 = ray(train, 30 * (cam - 1), u2, v2)
            n = np.cross(d1, d2)
            assert abs(np.dot(o2 - o1, n)) / np.linalg.norm(n) < 1e-5, (cam, u, v)


def test_a_still_of_the_rig_is_an_llff_scene_of_that_frame(video_master, tmp_path, load_benchmark):
    """benchmarks/make_rig_still.py: frame k of every video, in name order, with the rig's poses, read back by the
    LLFF parser (the static-scene check the benchmarks run on the video rigs)."""
    from darenerf_plugin.data_parsers.llff import LLFFDataParserConfig
    from darenerf_plugin.data_parsers.llff import detect as llff_detect

    out = tmp_path / "still"
    load_benchmark("make_rig_still").write_still(video_master, 5, out)
    assert llff_detect(out)
    videos = sorted(video_master.glob("cam*.mp4"))
    train = LLFFDataParserConfig(data=out, holdout_every=2).setup().get_outputs("train")
    # holdout_every 2 keeps images 1 and 3 (cam01, cam04) for training
    for i, k in enumerate([1, 3]):
        np.testing.assert_array_equal(train.images.image(i), decoded(videos[k])[5])
    assert not np.array_equal(decoded(videos[1])[5], decoded(videos[1])[0])  # the frame index matters
    np.testing.assert_array_equal(np.load(out / "poses_bounds.npy"), rig_rows(4))


def test_one_frame_is_a_still_scene(video_scene, tmp_path):
    """max_frames 1: every image has time 0, so the rig trains as a static forward-facing scene (no time planes)."""
    info = config(video_scene, tmp_path, max_frames=1).setup().scene_info()
    assert (info.dynamic, info.num_times, info.forward_facing) == (False, 1, True)
    assert info.kind_why == "all 3 training images have time 0"
    assert config(video_scene, tmp_path, max_frames=2).setup().scene_info().dynamic
