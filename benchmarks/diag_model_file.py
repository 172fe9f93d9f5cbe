"""Diagnostic: the model file's size and the test PSNR of the model rebuilt from it, over bit-depth settings.

For each trained run (``--run``, several allowed) the script encodes the model file (``darenerf-export``'s
format) once per ``--settings`` entry, rebuilds the model from the bytes, renders the test views and scores
them, then puts the fp32 parameters back. A setting is ``LOW/HIGH/DENSE/NET``: bits of the DTCWT lowpass, of the
highpass subbands, of dense texels and lines (HexPlane / TensoRF planes, static scenes' lines) and of the
networks (32 = fp32, 16 = fp16, 8 = quantised per tensor). ``default`` is the shipped ``ExportOptions()``; ``8/8/8/32``
is the paper's / MWN's accounting (8-bit grid values, fp32 networks). The fp32 model is scored first, so every
row has its difference to it.

Usage::

    python benchmarks/diag_model_file.py --run RUN [RUN ...] --settings 8/8/8/32 8/8/8/16 default 5/6/8/16 \\
        --json outputs/diag_model_file.json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch

import benchlib
from darenerf_plugin.engine.evaluate import evaluate_images, evenly_spaced
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.export.evaluation import decoded_psnr
from darenerf_plugin.export.model_file import ExportOptions, decode_model, encode_model, summarize


def parse_setting(text: str) -> ExportOptions:
    """``default`` or ``LOW/HIGH/DENSE/NET`` (see the module docstring) as export options."""
    if text == "default":
        return ExportOptions()
    try:
        low, high, dense, net = (int(v) for v in text.split("/"))
        return ExportOptions(bits=dense, lowpass_bits=low, highpass_bits=high, network_bits=net)
    except ValueError as exc:
        raise SystemExit(f"--settings {text!r}: expected LOW/HIGH/DENSE/NET integers or 'default' ({exc})") from None


def measure(run: Path, settings: list[str], eval_images: int, device: str) -> list[dict[str, Any]]:
    loaded = load_run(run, device=device)
    model, dm = loaded.pipeline.model, loaded.pipeline.datamanager
    ids = evenly_spaced(dm.num_eval_images(), eval_images) if eval_images > 0 else None
    base = evaluate_images(model, dm, ids, ("psnr",)).means()["psnr"]
    rows = [{"run": str(run), "setting": "fp32", "bytes": None, "psnr": base, "delta": 0.0}]
    for text in settings:
        options = parse_setting(text)
        data, header = encode_model(model, method=loaded.config.method_name, step=loaded.step, options=options)
        summary = summarize(model, data, header)
        psnr = decoded_psnr(model, dm, decode_model(data)[1], ids)
        rows.append({"run": str(run), "setting": text, "bytes": summary.file_bytes,
                     "of_dense": summary.file_bytes / summary.dense_bytes, "sections": summary.section_bytes,
                     "psnr": psnr, "delta": psnr - base})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, nargs="+", required=True, help="trained run folders")
    ap.add_argument("--settings", nargs="+", default=["8/8/8/32", "8/8/8/16", "default", "5/6/8/16"],
                    help="LOW/HIGH/DENSE/NET bit settings, or 'default' (the shipped export options)")
    ap.add_argument("--eval-images", type=int, default=0, help="test views scored (evenly spaced; 0 = all)")
    benchlib.add_common_args(ap, repeats=1)
    args = ap.parse_args()
    benchlib.setup(args)
    rows = [row for run in args.run for row in measure(run, args.settings, args.eval_images, args.device)]
    table = [[r["run"], r["setting"], r["bytes"] if r["bytes"] is not None else "-",
              f"{100 * r['of_dense']:.3f} %" if r["bytes"] is not None else "-", f"{r['psnr']:.4f}",
              f"{r['delta']:+.4f}"] for r in rows]
    print(benchlib.markdown_table(["run", "setting", "file bytes", "of dense", "PSNR", "- fp32"], table))
    if args.json:
        benchlib.write_json(args.json, {"args": vars(args), "rows": rows})


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
