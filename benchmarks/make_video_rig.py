"""A multi-view video scene in the Plenoptic (DyNeRF) format, rendered with Blender: ``camNN.mp4`` +
``poses_bounds.npy``, for checking the video path on a rig it was not tuned on.

    python benchmarks/make_video_rig.py --output scenes/arc8 --cameras 8 --arc-degrees 70

renders an animated room (a brick wall, a checkered floor, a turning monkey head, a bouncing ball, a sliding box,
a swinging bar; ``blender_video_rig_scene.py``) from ``--cameras`` cameras on a horizontal arc (cam00 at its
centre, the test view), and writes what a Neural 3D Video capture holds: one H.264 video per camera (yuv420p,
crf 10, as the shared rigs) and one LLFF row per camera ([down, right, backwards] rotation columns, translation,
[H, W, focal], then the near / far z-depth of what the camera sees), and the Blender camera matrices in
``rig_cameras.json``. Needs Blender on PATH (Debian: ``apt-get install blender``); the ffmpeg binary comes with
imageio-ffmpeg.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from darenerf_plugin.data.poses import opengl_to_llff

SCENE_SCRIPT = Path(__file__).resolve().parent / "blender_video_rig_scene.py"


def llff_rows(cameras: dict) -> np.ndarray:
    """poses_bounds.npy rows from Blender camera-to-world matrices (OpenGL camera axes: right, up, backwards)."""
    c2w = np.asarray([cam["c2w"] for cam in cameras["cameras"]], dtype=np.float64)[:, :3]
    hwf = np.asarray([[cameras["height"], cameras["width"], cam["focal"]] for cam in cameras["cameras"]])
    mats = np.concatenate([opengl_to_llff(c2w), hwf[:, :, None]], axis=2)
    bounds = np.asarray([cam["near_far"] for cam in cameras["cameras"]], dtype=np.float64)
    return np.concatenate([mats.reshape(len(mats), 15), bounds], axis=1)


def encode(png_dir: Path, video: Path, fps: int) -> None:
    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-framerate", str(fps), "-i",
           str(png_dir / "%03d.png"), "-c:v", "libx264", "-preset", "veryslow", "-crf", "10", "-pix_fmt", "yuv420p",
           str(video)]
    subprocess.run(cmd, check=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", type=Path, required=True, help="dataset folder to write")
    ap.add_argument("--cameras", type=int, default=8, help="cameras in the rig (cam00 = test view)")
    ap.add_argument("--arc-degrees", type=float, default=70.0, help="angle the rig's arc spans")
    ap.add_argument("--radius", type=float, default=4.5, help="camera distance from the point they look at")
    ap.add_argument("--frames", type=int, default=30, help="frames per camera (30 fps)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--samples", type=int, default=32, help="Cycles samples per pixel")
    ap.add_argument("--surfaces", choices=("patterned", "noise"), default="patterned",
                    help="the wall and the floor as bricks and checks (periodic) or as aperiodic noise")
    ap.add_argument("--blender", default="blender", help="Blender executable")
    args = ap.parse_args()
    if shutil.which(args.blender) is None:
        print(f"error: {args.blender} not found (Debian: apt-get install blender)", file=sys.stderr)
        return 2
    work = args.output / "render"
    t0 = time.perf_counter()
    subprocess.run([args.blender, "-b", "--python", str(SCENE_SCRIPT), "--", "--out", str(work),
                    "--cameras", str(args.cameras), "--arc-degrees", str(args.arc_degrees),
                    "--radius", str(args.radius), "--frames", str(args.frames), "--width", str(args.width),
                    "--height", str(args.height), "--samples", str(args.samples), "--surfaces", args.surfaces],
                   check=True, stdout=subprocess.DEVNULL)
    cameras = json.loads((work / "cameras.json").read_text())
    for cam in cameras["cameras"]:
        encode(work / "png" / cam["name"], args.output / f"{cam['name']}.mp4", 30)
    np.save(args.output / "poses_bounds.npy", llff_rows(cameras))
    # the Blender poses and depth ranges stay beside the videos (as the shared scenes' gt_cameras.json)
    shutil.move(work / "cameras.json", args.output / "rig_cameras.json")
    shutil.rmtree(work)
    print(f"{args.output}: {len(cameras['cameras'])} cameras x {args.frames} frames at {args.width}x{args.height} "
          f"in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
