"""``darenerf-eval --run DIR [--output PATH]``: evaluate a trained run on its test split."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.configs.checks import check_config, flag, ray_chunk
from darenerf_plugin.cli.common import cli_errors, run_dir_arg
from darenerf_plugin.errors import ConfigError

PROG = "darenerf-eval"


@dataclasses.dataclass
class EvalArgs:
    """Evaluate a trained run on every test image: PSNR, SSIM, MS-SSIM / D-SSIM, LPIPS (AlexNet and VGG),
    rendering speed and model size, written as JSON (nerfstudio ns-eval layout plus per-image values)."""

    run: Path
    """The run folder (holds config.json and checkpoints/)."""
    data: Path | None = None
    """The dataset folder, when it has moved since training (default: the folder recorded in the run's
    config.json; the checkpoint is still checked against that config)."""
    output: Path | None = None
    """Where to write the JSON (default: <run>/eval.json)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render."""
    chunk: int = -1
    """Rays per rendering chunk; -1 = automatic (on CPU about 2^19 sample slots, e.g. 950 rays at 550 samples per ray,
    which renders 1.7-2x faster than 8192-ray chunks; on CUDA 8192)."""
    compressed: bool = False
    """Also write the compressed model file (<run>/model.drnf, as darenerf-export) and evaluate the model rebuilt
    from it: results.model_bytes_compressed, results.psnr_compressed (rendered again only where its decoded planes
    differ), results.model_file (the file's format version and bit depths) and, for masked models,
    results.mask_kept_fraction. Without it nothing but the JSON is written;
    DaReNeRF-S still reports its compressed size and kept fraction (encoded in memory, not rendered)."""
    render_output: Path | None = None
    """Also write every test view's renders to this folder (test/<name>.png beside <name>_gt.png, test/depth/,
    test/accumulation/ and their mp4s, as darenerf-render writes them), from the same single render that is scored
    (ns-eval's --render-output-path)."""
    outputs: tuple[Literal["rgb", "depth", "accumulation"], ...] = ("rgb",)
    """What --render-output writes per view: rgb, depth (turbo PNG + raw .npy), accumulation."""


def main(args: EvalArgs) -> Path:
    from darenerf_plugin.engine.evaluate import ALL_METRICS, eval_json, evaluate_images, write_eval
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.errors import NonFiniteRender
    from darenerf_plugin.export.evaluation import compressed_results, compressed_summary, file_settings, is_masked
    from darenerf_plugin.export.model_file import SUFFIX

    check_config(args)
    for name, problem in ray_chunk("chunk", args.chunk):
        raise ConfigError(f"{flag([name])} {problem}")
    run = run_dir_arg(args.run)
    loaded = load_run(run, device=args.device, data=args.data)
    dm = loaded.pipeline.datamanager
    if dm.num_eval_images() == 0:
        raise ConfigError(f"{loaded.config.data}: the dataset has no test images")
    writer = on_outputs = None
    if args.render_output is not None:
        from darenerf_plugin.engine.render import FrameWriter, RenderOptions, frame_outputs

        writer = FrameWriter(args.render_output, "test",
                             RenderOptions(outputs=tuple(dict.fromkeys(args.outputs)) or ("rgb",), chunk=args.chunk))
        h, w = dm.test.images.hw
        names = dm.test.image_names

        def on_outputs(i, outputs, gt):  # noqa: ANN001, ANN202
            writer.add(Path(names[i]).stem, frame_outputs(loaded, outputs, h, w), gt)
    ev = evaluate_images(loaded.pipeline.model, dm, None, ALL_METRICS, chunk=args.chunk, on_outputs=on_outputs,
                         progress="evaluate")
    if writer is not None:
        writer.close()
    extra = None
    model = loaded.pipeline.model
    if args.compressed:
        extra = compressed_results(loaded, run / f"model{SUFFIX}", ev, chunk=args.chunk)
    elif is_masked(model):
        summary = compressed_summary(model, loaded.config.method_name, loaded.step)
        extra = {"model_bytes_compressed": summary.file_bytes, "mask_kept_fraction": summary.kept_fraction,
                 "model_file": file_settings()}
    result = eval_json(loaded, ev, extra_results=extra)
    out = args.output or run / "eval.json"
    write_eval(result, out)
    r = result["results"]
    fmt = lambda v, p=3: "n/a" if v is None else f"{v:.{p}f}"  # noqa: E731
    print(f"{result['method_name']} on {result['experiment_name']} ({result['num_images']} test images, "
          f"step {result['steps']}): PSNR {fmt(r['psnr'], 2)}  SSIM {fmt(r['ssim'])}  D-SSIM {fmt(r['dssim'], 4)}  "
          f"LPIPS ({result['lpips_net']}) {fmt(r['lpips'])} [alex {fmt(r['lpips_alex'])} vgg {fmt(r['lpips_vgg'])}]")
    if extra is not None:
        kept = f", kept {fmt(r['mask_kept_fraction'], 4)}" if "mask_kept_fraction" in r else ""
        psnr_c = f", PSNR {fmt(r['psnr_compressed'], 2)}" if "psnr_compressed" in r else ""
        print(f"  compressed: {r['model_bytes_compressed']} bytes (dense fp32 {r['model_bytes_dense']}){kept}{psnr_c}")
    for net, why in result["lpips_unavailable"].items():
        print(f"  LPIPS {net}: null ({why})")
    print(f"  -> {out}" + (f" (renders in {args.render_output})" if writer is not None else ""))
    if r["num_nonfinite"]:
        raise NonFiniteRender(f"{r['num_nonfinite']} of {result['num_images']} test renders hold NaN or infinity; "
                              f"their metrics and every mean are null in {out}")
    return out


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(EvalArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
