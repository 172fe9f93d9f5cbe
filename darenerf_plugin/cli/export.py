"""``darenerf-export --run DIR [--output PATH]``: write a trained run's compressed model file."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.cli.common import cli_errors, run_dir_arg
from darenerf_plugin.configs.checks import check_config, flag

PROG = "darenerf-export"


@dataclasses.dataclass
class ExportArgs:
    """Write the compressed model file of a trained run: kept DTCWT coefficients quantised per tensor (lowpass 6,
    highpass 5 bits; dense planes and lines 8), masks and the occupancy grid bit-packed, networks in fp16, small
    buffers as they are, all lzma-coded (the format is documented in darenerf_plugin/export/model_file.py).
    darenerf-eval reports its size and the PSNR of the reloaded model."""

    run: Path
    """The run folder (holds config.json and checkpoints/)."""
    data: Path | None = None
    """The dataset folder, when it has moved since training (default: the folder recorded in the run's
    config.json; the checkpoint is still checked against that config)."""
    output: Path | None = None
    """Where to write the file (default: <run>/model.drnf)."""
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    """Where to load the model (the file is written from CPU tensors either way)."""
    bits: int = 8
    """Bits per quantised dense texel (HexPlane / TensoRF planes) and line value (1..16)."""
    lowpass_bits: int | None = 6
    """Bits of the DTCWT lowpass coefficients (1..16; None: --bits)."""
    highpass_bits: int | None = 5
    """Bits of the DTCWT highpass (oriented subband) coefficients (1..16; None: --bits). These defaults cost
    0.001-0.032 dB against the fp32 model on the DaReNeRF-S runs measured, 0.027-0.047 dB on dense DaReNeRF
    (BENCHMARKS.md, "Model file version 2")."""
    values_codec: Literal["lzma", "zlib", "raw"] = "lzma"
    """Entropy coder of the quantised codes; raw = one byte per kept coefficient (the paper's "8-bit*" size)."""
    network_bits: Literal[8, 16, 32] = 16
    """Storage of the colour MLP, app basis and density weights: 16 = fp16, 32 = fp32 (as MWN), 8 = quantised per
    tensor like the planes."""


def main(args: ExportArgs) -> Path:
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.errors import ConfigError
    from darenerf_plugin.export.model_file import SUFFIX, ExportOptions, write_model_file

    check_config(args)
    try:
        options = ExportOptions(bits=args.bits, lowpass_bits=args.lowpass_bits, highpass_bits=args.highpass_bits,
                                values_codec=args.values_codec, network_bits=args.network_bits)
    except ValueError as exc:  # "lowpass_bits must be in 1..16, got 17": named as the flag it came from
        field, _, rest = str(exc).partition(" ")
        raise ConfigError(f"{flag([field])} {rest}" if field.isidentifier() else str(exc)) from None
    run = run_dir_arg(args.run)
    loaded = load_run(run, device=args.device, data=args.data)
    out = args.output or run / f"model{SUFFIX}"
    summary = write_model_file(loaded.pipeline.model, out, method=loaded.config.method_name, step=loaded.step,
                               options=options)
    mib = 1024 * 1024
    kept = f", kept {summary.kept_fraction:.2%} of {summary.coefficients} coefficients" if summary.masked else ""
    sections = ", ".join(f"{k} {v} (decoded {summary.decoded_bytes[k]})" for k, v in summary.section_bytes.items())
    print(f"{loaded.config.method_name} (step {loaded.step}): {summary.file_bytes} bytes "
          f"({summary.file_bytes / mib:.2f} MiB) vs {summary.dense_bytes} dense fp32 "
          f"({summary.dense_bytes / max(summary.file_bytes, 1):.1f}x smaller){kept}")
    print(f"  sections: {sections}")
    print(f"  -> {out}")
    return out


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(ExportArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
