"""Diagnostic: where a trained run puts its density. Renders some test and training views of a run and prints
their PSNR and the expected ray depth (the ray parameter t: in NDC t in [0, 1] spans near plane to infinity, in
world space it is the distance along the unit ray). A run whose depth sits at the near end of every view, in
training and test views alike, explains its training views by floaters in front of the scene (BENCHMARKS.md,
"NDC and camera count").

Usage::

    python benchmarks/diag_depth.py --run outputs/some-run [--train 0 2] [--test 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.eval.metrics import psnr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--train", type=int, nargs="*", default=[0], help="training image indices")
    ap.add_argument("--test", type=int, nargs="*", default=[0], help="test image indices")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_run(args.run, device="cpu")
    dm, model = loaded.pipeline.datamanager, loaded.pipeline.model
    space = "NDC t" if dm.plan.ndc else "world distance"
    print(f"{args.run}: step {loaded.step}, rays in {'NDC' if dm.plan.ndc else 'world space'} "
          f"(sampled over [{dm.plan.near:.3g}, {dm.plan.far:.3g}])")
    with torch.no_grad():
        for data, ids in ((dm.test, args.test), (dm.train, args.train)):
            for i in ids:
                batch, gt = dm.eval_image(i, data=data)
                out = model.render(batch, chunk=8192)
                pred = out["rgb"].view(gt.shape).clamp(0, 1)
                depth = out["depth"]
                print(f"  {data.split:5s} {data.image_names[i]:>14s}  PSNR {float(psnr(pred, gt)):6.2f}  "
                      f"{space}: mean {float(depth.mean()):.3f}, 5-95 % "
                      f"{float(depth.quantile(0.05)):.3f}-{float(depth.quantile(0.95)):.3f}")


if __name__ == "__main__":
    main()
