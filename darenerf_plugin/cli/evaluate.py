"""``darenerf-eval --run DIR [--output PATH]``: evaluate a trained run on its test split."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.cli.common import cli_errors, run_dir_arg

PROG = "darenerf-eval"


@dataclasses.dataclass
class EvalArgs:
    """Evaluate a trained run on every test image: PSNR, SSIM, MS-SSIM / D-SSIM, LPIPS (AlexNet and VGG),
    rendering speed and model size, written as JSON (nerfstudio ns-eval layout plus per-image values)."""

    run: Path
    """The run folder (holds config.json and checkpoints/)."""
    output: Path | None = None
    """Where to write the JSON (default: <run>/eval.json)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render."""
    chunk: int = 8192
    """Rays per rendering chunk."""
    compressed: Literal["auto", "on", "off"] = "auto"
    """Also write the compressed model file (<run>/model.drnf, as darenerf-export) and report its size
    (results.model_bytes_compressed), the PSNR of the model reloaded from it (results.psnr_compressed) and, for
    masked models, results.mask_kept_fraction. auto: on for DaRe planes, off for dense planes."""


def main(args: EvalArgs) -> Path:
    from darenerf_plugin.engine.evaluate import evaluate, write_eval
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.export.evaluation import compressed_results, has_dare_planes
    from darenerf_plugin.export.model_file import SUFFIX

    run = run_dir_arg(args.run)
    loaded = load_run(run, device=args.device)
    extra = None
    if args.compressed == "on" or (args.compressed == "auto" and has_dare_planes(loaded)):
        extra = compressed_results(loaded, run / f"model{SUFFIX}", chunk=args.chunk)
    result = evaluate(loaded, chunk=args.chunk, extra_results=extra)
    out = args.output or run / "eval.json"
    write_eval(result, out)
    r = result["results"]
    fmt = lambda v, p=3: "n/a" if v is None else f"{v:.{p}f}"  # noqa: E731
    print(f"{result['method_name']} on {result['experiment_name']} ({result['num_images']} test images, "
          f"step {result['steps']}): PSNR {fmt(r['psnr'], 2)}  SSIM {fmt(r['ssim'])}  D-SSIM {fmt(r['dssim'], 4)}  "
          f"LPIPS alex {fmt(r['lpips_alex'])} vgg {fmt(r['lpips_vgg'])}")
    if extra is not None:
        kept = f", kept {fmt(r['mask_kept_fraction'], 4)}" if "mask_kept_fraction" in r else ""
        print(f"  compressed: {r['model_bytes_compressed']} bytes (dense fp32 {r['model_bytes_dense']}){kept}, "
              f"PSNR {fmt(r['psnr_compressed'], 2)}")
    for net, why in result["lpips_unavailable"].items():
        print(f"  LPIPS {net}: null ({why})")
    print(f"  -> {out}")
    return out


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(EvalArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
