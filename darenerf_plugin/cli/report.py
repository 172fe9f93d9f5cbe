"""``darenerf-report --data DIR --output DIR [--mode MODE] [options] [-- darenerf-train flags]``.

Trains several methods (or ablation variants of one) on one scene under the same wall-clock budgets, evaluates
test PSNR / SSIM / D-SSIM / LPIPS at every budget and step checkpoint, and writes ``report.json`` plus
``report.md`` and PNG plots rendered from it. Everything after ``--`` is passed to darenerf-train's parser for
every variant (e.g. ``-- --datamanager.batch-size 1024``).
"""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.configs.checks import check_config, flag, ray_chunk
from darenerf_plugin.cli.common import cli_errors
from darenerf_plugin.errors import ConfigError

PROG = "darenerf-report"
_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """``30``, ``30s``, ``1.5m``, ``10min``, ``2h`` -> seconds."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*([a-z]*)\s*", text.lower())
    if not m or m.group(2) not in _UNITS:
        raise ConfigError(f"--budgets: cannot read {text!r} as a duration (e.g. 30, 90s, 2m, 10min, 1h)")
    return float(m.group(1)) * _UNITS[m.group(2)]


def _modes_help() -> str:
    from darenerf_plugin.report.modes import MODES

    return "\n".join(f"  {m.name:<15} {m.help}" for m in MODES.values())


@dataclasses.dataclass
class ReportArgs:
    """Train methods / ablation variants on one scene under the same budgets; write report.json, report.md and
    PSNR-vs-time / PSNR-vs-size plots. Re-running the same command resumes (finished variants are reused)."""

    data: Path | None = None
    """Dataset folder (any format darenerf-train reads)."""
    output: Path | None = None
    """Report folder: report.json, report.md, *.png, and runs/<variant>/ (normal run folders)."""
    mode: Literal["compare", "equal-time", "levels", "mask-weight", "train-fraction", "filters"] = "compare"
    """compare: darenerf, darenerf-s, baseline; equal-time: table S8; levels: S7; mask-weight: S6;
    train-fraction: S9; filters: level-1 wavelet filters."""
    methods: tuple[str, ...] | None = None
    """Methods to run (default: the mode's; the baseline is found from the registry for the scene's kind)."""
    values: tuple[str, ...] | None = None
    """The swept values of an ablation mode (levels: 1 2 3; mask-weight: 1e-10 5e-11 2.5e-11 0;
    train-fraction: 0.75 0.5; filters: near_sym_a near_sym_b antonini legall)."""
    budgets: tuple[str, ...] | None = None
    """Wall-clock training budgets (30, 90s, 2m, 10min ...); default: 30s 1m 2m 5m 10m for compare / equal-time,
    none (train to max_steps) for the ablations. Pass --budgets with no value for none."""
    steps: tuple[int, ...] = (500, 1000, 2000)
    """Step checkpoints, evaluated when reached (pass --steps with no value for none)."""
    preset: Literal["quick", "paper"] = "quick"
    """darenerf-train preset of every variant."""
    max_steps: int | None = None
    """Override the preset's max_steps (a variant stops at max_steps or its largest budget, first reached)."""
    seed: int = 42
    """Seed of every variant (when --seeds is not given; a single --seeds value replaces it)."""
    seeds: tuple[int, ...] = ()
    """Train every variant once per seed (e.g. --seeds 0 1 2): report.md then adds PSNR mean +- std over seeds
    and the difference to the baseline paired by seed, with its spread."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Device of every variant."""
    threads: int = 0
    """torch CPU threads (0 = torch's default)."""
    eval_images: int = 4
    """Test images per checkpoint evaluation (evenly spaced; the same for every checkpoint and variant)."""
    final_images: int | None = None
    """Test images of the final evaluation (default: all)."""
    lpips: Literal["auto", "alex", "vgg", "both", "none"] = "auto"
    """LPIPS backbone (auto: VGG on D-NeRF data, AlexNet otherwise, as the paper)."""
    max_overhead: float = 0.15
    """Non-training time allowed per variant as a fraction of its largest budget; evaluations are cut to fewer
    images (and flagged) to stay within it."""
    eval_chunk: int = -1
    """Rays per rendering chunk; -1 = automatic (on CPU about 2^19 sample slots, e.g. 950 rays at 550 samples per ray,
    which renders 1.7-2x faster than 8192-ray chunks; on CUDA 8192)."""
    compressed: Literal["masked", "all", "none"] = "masked"
    """Which variants get a compressed size from darenerf_plugin.export (masked = DaReNeRF-S)."""
    compressed_every: bool = False
    """Compressed size at every evaluation (default: the first and the final; an export takes seconds)."""
    checkpoint_at_evals: bool = False
    """Checkpoint at every evaluation for a finer resume (default: the first and the final evaluation, and the
    trainer's --checkpoint-every)."""
    turns: float = 0.0
    """Train the variants in turns of this many seconds of training each (e.g. 10) instead of one after the other:
    the machine's speed drifting during the report then meets every variant alike, which equal-time figures and
    step-cost ratios need. Results are those of the variants trained alone; every variant is held in memory."""
    format: str | None = None
    """Dataset format (default: detected)."""
    rerun: tuple[str, ...] = ()
    """Variants whose stored results are discarded and trained again. Without it, results stored under other
    settings are refused, naming the fields; sizes measured under other model-file settings (bit depths) are
    re-encoded from the run's checkpoints instead, nothing retrained."""
    render_only: bool = False
    """Only re-render report.md and the plots from <output>/report.json."""
    quiet: bool = False
    """No progress output."""


def settings_from(args: ReportArgs, train_args: list[str]):
    from darenerf_plugin.report.modes import MODES
    from darenerf_plugin.report.runner import ReportSettings

    mode = MODES[args.mode]
    budgets = mode.default_budgets if args.budgets is None else tuple(parse_duration(b) for b in args.budgets)
    # one --seeds value is the seed of every variant (names stay unsuffixed: nothing to average over)
    seed = args.seeds[0] if len(args.seeds) == 1 else args.seed
    return ReportSettings(budgets=budgets, steps=tuple(args.steps), preset=args.preset, max_steps=args.max_steps,
                          seed=seed, device=args.device, threads=args.threads, train_args=tuple(train_args),
                          eval_images=args.eval_images, final_images=args.final_images, lpips=args.lpips,
                          max_overhead=args.max_overhead, eval_chunk=args.eval_chunk, data_format=args.format,
                          compressed=args.compressed, compressed_every=args.compressed_every,
                          checkpoint_at_evals=args.checkpoint_at_evals, turns=args.turns)


def modes_baseline(ctx) -> str | None:
    """The scene's baseline method (paired differences over seeds are taken against it), None if there is none."""
    try:
        return ctx.baseline()
    except ConfigError:
        return None


def main(argv: list[str] | None = None) -> dict | None:
    argv = list(sys.argv[1:] if argv is None else argv)
    train_args: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, train_args = argv[:i], argv[i + 1:]
    args = tyro.cli(ReportArgs, args=argv, prog=PROG,
                    description=(ReportArgs.__doc__ or "") + "\n\nmodes:\n" + _modes_help()
                    + "\n\nFlags after `--` go to darenerf-train's parser for every variant, e.g. "
                      "`-- --datamanager.batch-size 1024`.")
    from darenerf_plugin.launch import scene_info
    from darenerf_plugin.report.modes import MODES, ModeContext, build_variants, parse_values
    from darenerf_plugin.data.validate import read_json_object
    from darenerf_plugin.errors import DataError
    from darenerf_plugin.report.render import render_report
    from darenerf_plugin.report.runner import REPORT_FORMAT, run_report
    from darenerf_plugin.report.seeds import with_seeds

    check_config(args)
    if args.output is None:
        raise ConfigError("--output DIR is required (the report folder)")
    for name, problem in ray_chunk("eval_chunk", args.eval_chunk):
        raise ConfigError(f"{flag([name])} {problem}")
    if args.render_only:
        path = Path(args.output) / "report.json"
        if not path.is_file():
            raise ConfigError(f"{path}: no report to render")
        report = read_json_object(path)
        if report.get("format") != REPORT_FORMAT:
            raise DataError(path, "format", f"not a darenerf report (format {report.get('format')!r}, expected "
                                            f"{REPORT_FORMAT!r})")
        try:
            written = render_report(report, Path(args.output))
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, ZeroDivisionError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
            raise DataError(path, None, f"malformed report ({what}); nothing was rendered") from None
        for p in written:
            print(f"[report] wrote {p}")
        return report
    if args.data is None:
        raise ConfigError("--data DIR is required (the dataset folder)")
    settings = settings_from(args, train_args)
    data = Path(args.data).expanduser().resolve()
    scene = scene_info(data, args.format)
    ctx = ModeContext(scene=scene, preset=args.preset, methods=args.methods,
                      values=parse_values(args.mode, args.values))
    variants = with_seeds(build_variants(args.mode, ctx), tuple(args.seeds))
    mode = MODES[args.mode]
    if not args.quiet:
        print(f"[report] {mode.title}: {len(variants)} variant(s) on {data.name} ({scene.kind}): "
              f"{', '.join(v.name for v in variants)}", file=sys.stderr)
        if settings.budgets:
            total = len(variants) * settings.budgets[-1]
            print(f"[report] training time {total:g} s; with at most {settings.max_overhead:.0%} evaluation and "
                  f"other overhead per variant: <= {total * (1 + settings.max_overhead):.0f} s plus start-up "
                  f"(finished variants in {args.output} are reused)", file=sys.stderr)
    report = run_report(args.mode, f"{mode.title} on {data.name}", mode.summary_columns, data, Path(args.output),
                        variants, settings, rerun=tuple(args.rerun), quiet=args.quiet,
                        baseline=modes_baseline(ctx))
    out = Path(args.output).expanduser().resolve()
    print(f"[report] {out / 'report.md'} ({report['wall_seconds']:.0f} s)")
    return report


def entrypoint() -> None:
    with cli_errors(PROG):
        main()


if __name__ == "__main__":
    entrypoint()
