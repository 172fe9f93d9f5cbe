"""report.json -> report.md and the PNG plots: the only place tables and figures are made.

:func:`render_report` is a pure function of the report dict (no clock, no model, no file other than its
outputs), so the tables and plots agree with the JSON by construction and re-rendering a saved report.json gives
byte-identical files (``darenerf-report --render-only``; tests/report checks it). :func:`series` returns exactly
the points the plots draw.

Which PSNR is plotted: every checkpoint evaluates the *curve subset* (``eval_images`` evenly spaced test images,
the same for every checkpoint and variant), so the curves and the per-budget / per-step tables use the subset
mean; the summary table uses the final evaluation over all of its images (all test images by default).
"""

from __future__ import annotations

import math
from pathlib import Path
from collections.abc import Callable
from typing import Any

from darenerf_plugin.report import seeds
from darenerf_plugin.utils.io import atomic_write, atomic_write_text

MD_FILE = "report.md"
TIME_PLOT = "psnr_vs_time.png"
SIZE_PLOT = "psnr_vs_size.png"
NA = "—"


def _f(spec: str) -> Callable[[Any], str]:
    return lambda v: NA if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _mb(key: str) -> Callable[[dict[str, Any]], Any]:
    return lambda e: None if e.get(key) is None else e[key] / 1e6


def _lpips_key(report: dict[str, Any]) -> str | None:
    nets = report["settings"].get("lpips_nets") or []
    return f"lpips_{nets[0]}" if nets else None


# column key -> (header, value of an evaluation, formatter); "lpips" resolves to the report's first LPIPS net
COLUMNS: dict[str, tuple[str, Callable[[dict[str, Any]], Any], Callable[[Any], str]]] = {
    "step": ("steps", lambda e: e["step"], _f("d")),
    "train_seconds": ("train s", lambda e: e["train_seconds"], _f(".1f")),
    "seconds_per_step": ("s / step", lambda e: e["train_seconds"] / e["step"] if e["step"] else None, _f(".3f")),
    "psnr": ("PSNR", lambda e: e.get("psnr"), _f(".2f")),
    "ssim": ("SSIM", lambda e: e.get("ssim"), _f(".4f")),
    "dssim": ("D-SSIM", lambda e: e.get("dssim"), _f(".4f")),
    "dense_mb": ("dense MB", _mb("dense_bytes"), _f(".2f")),
    "kept_mb": ("kept MB (est.)", _mb("kept_bytes"), _f(".2f")),
    "compressed_mb": ("compressed MB", _mb("compressed_bytes"), _f(".2f")),
    "sparsity": ("sparsity", lambda e: e.get("sparsity"), _f(".1%")),
}


def _column(report: dict[str, Any], key: str) -> tuple[str, Callable[[dict[str, Any]], Any], Callable[[Any], str]]:
    if key == "lpips":
        lk = _lpips_key(report)
        if lk is None:
            return "LPIPS", lambda e: None, _f(".4f")
        return f"LPIPS ({lk[6:]})", lambda e, k=lk: e.get(k), _f(".4f")
    return COLUMNS[key]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def final_evaluation(entry: dict[str, Any]) -> dict[str, Any] | None:
    finals = [e for e in entry["evaluations"] if e["final"]]
    if finals:
        return finals[-1]
    return entry["evaluations"][-1] if entry["evaluations"] else None


def _trigger_eval(entry: dict[str, Any], kind: str, value: int | float) -> dict[str, Any] | None:
    for e in entry["evaluations"]:
        if any(t["kind"] == kind and t["value"] == value for t in e["triggers"]):
            return e
    return None


def series(report: dict[str, Any]) -> dict[str, dict[str, list[float]]]:
    """Per variant: ``time`` (training seconds), ``psnr`` (curve-subset PSNR), ``dense_mb`` and, where known,
    ``compressed_mb`` at every evaluation with a PSNR, in training-time order: the points the plots draw."""
    out: dict[str, dict[str, list[float]]] = {}
    for entry in report["variants"]:
        evals = sorted((e for e in entry["evaluations"] if e["curve"].get("psnr") is not None),
                       key=lambda e: (e["train_seconds"], e["step"]))
        s: dict[str, list[float]] = {"time": [e["train_seconds"] for e in evals],
                                     "psnr": [e["curve"]["psnr"] for e in evals],
                                     "dense_mb": [e["dense_bytes"] / 1e6 for e in evals]}
        comp = [e for e in evals if e.get("compressed_bytes") is not None]
        if comp:
            s["compressed_mb"] = [e["compressed_bytes"] / 1e6 for e in comp]
            s["compressed_psnr"] = [e["curve"]["psnr"] for e in comp]
        out[entry["name"]] = s
    return out


# ------------------------------------------------------------------------------------------------------ markdown
def _file_description(mf: dict[str, Any]) -> str:
    """One evaluation's model-file settings (``export.evaluation.file_settings``) in words."""
    return (f"version {mf.get('version')}, DTCWT lowpass {mf.get('lowpass_bits')} / highpass "
            f"{mf.get('highpass_bits')} bits, dense {mf.get('bits')}, networks {mf.get('network_bits')}, "
            f"{mf.get('values_codec')}")


def render_markdown(report: dict[str, Any]) -> str:
    st, sc = report["settings"], report["scene"]
    lk = _lpips_key(report)
    lines = [f"# {report['title']}", ""]
    lines.append(f"Scene `{sc['name']}` ({sc['kind']}, {sc['family']}, {sc['image_hw'][1]}x{sc['image_hw'][0]}, "
                 f"{sc['num_train_images']} training images), mode `{report['mode']}`. Tables and plots are rendered "
                 f"from `report.json`.")
    lines.append("")
    budgets = st["budgets"]
    lines.append(f"- budgets (training seconds): {', '.join(f'{b:g}' for b in budgets) or 'none (train to max_steps)'}"
                 f"; step checkpoints: {', '.join(str(s) for s in st['steps']) or 'none'}")
    # without --max-steps each variant's comes from its training config (the preset, or the extra flags)
    own = sorted({v["max_steps"] for v in report["variants"] if v.get("max_steps") is not None})
    steps = st["max_steps"] if st["max_steps"] is not None else (" / ".join(map(str, own)) or "preset")
    lines.append(f"- preset `{st['preset']}`, max_steps {steps}"
                 f", seed {st['seed']}, device `{st['device']}`, threads {st['threads'] or 'default'}"
                 + (f", extra flags `{' '.join(st['train_args'])}`" if st["train_args"] else ""))
    if st.get("turns"):  # (without turns the variants trained one after the other here, or in other commands)
        lines.append(f"- variants trained in turns of {st['turns']:g} s of training each (the machine's drift met "
                     f"alike)")
    lines.append(f"- evaluation: {st['eval_images']} test images per checkpoint (the curve subset), final: "
                 f"{st['final_images'] or 'all'}; LPIPS {', '.join(st['lpips_nets']) or 'off'}"
                 + "".join(f" (LPIPS-{n} unavailable: {why})" for n, why in st["lpips_unavailable"].items()))
    seen = []
    for entry in report["variants"]:
        for m in entry.get("machines", []):
            gpu = f", GPU {m['gpu']}" if m.get("gpu") else ""
            desc = f"{m.get('cpu')}, {m.get('logical_cpus')} logical CPUs{gpu}, torch {m.get('torch')}"
            if desc not in seen:
                seen.append(desc)
    loads = [f"{e['name']} {m['load_average'][0]:g}" for e in report["variants"] for m in e.get("machines", [])
             if m.get("load_average")]
    lines.append(f"- machine{'s' if len(seen) > 1 else ''}: {'; '.join(seen) or NA}"
                 + (" (**variants trained on different machines: times are not comparable**)" if len(seen) > 1 else ""))
    if loads:
        lines.append(f"- 1-minute load average when each variant started (>{report['machine'].get('logical_cpus')}"
                     f" means other work shared the CPUs): {', '.join(loads)}")
    files = list(dict.fromkeys(_file_description(e["model_file"]) for entry in report["variants"]
                               for e in entry.get("evaluations", []) if isinstance(e.get("model_file"), dict)))
    if files:
        lines.append(f"- compressed sizes: model file {'; '.join(files)}"
                     + (" (**sizes measured with different file settings**)" if len(files) > 1 else ""))
    if not report.get("complete", False):
        lines.append("- **incomplete**: some variants have not finished (re-run the same command to resume)")
    lines.append("")

    # summary
    cols = [_column(report, k) for k in report["summary_columns"]]
    rows = []
    for entry in report["variants"]:
        fe = final_evaluation(entry)
        edits = "; ".join(e["describe"] for e in entry["edits"]) or "(method defaults)"
        stop = {"budget": "budget", "max_steps": "max_steps"}.get(entry.get("stop_reason") or "", entry["status"])
        vals = [fmt(get(fe)) if fe else NA for _, get, fmt in cols]
        rows.append([entry["name"], f"`{entry['method']}`", edits, stop, *vals, str(fe["num_images"]) if fe else NA])
    lines += ["## Summary (final evaluation of each variant)", ""]
    lines += _table(["variant", "method", "edits", "stopped by", *[h for h, _, _ in cols], "images"], rows)
    lines.append("")

    subset = None
    for entry in report["variants"]:
        for e in entry["evaluations"]:
            if not e["shrunk"]:
                subset = e["curve"]["image_ids"]
                break
        if subset is not None:
            break
    subset_txt = f"test images {subset}" if subset is not None else "the curve subset"
    any_missed = False
    if budgets:
        lines += [f"## PSNR at each wall-clock budget ({subset_txt})", ""]
        rows, steps_rows = [], []
        for entry in report["variants"]:
            fe = final_evaluation(entry)
            cells, scells = [], []
            for b in budgets:
                e = _trigger_eval(entry, "budget", b)
                if e is not None:
                    cells.append(_f(".2f")(e["curve"].get("psnr")) + ("*" if e["shrunk"] else ""))
                    scells.append(f"{e['step']} ({e['train_seconds']:.1f} s)")
                elif entry["status"] == "finished" and fe is not None:
                    any_missed = True
                    cells.append(_f(".2f")(fe["curve"].get("psnr")) + "†")
                    scells.append(f"{fe['step']} ({fe['train_seconds']:.1f} s)†")
                else:
                    cells.append(NA)
                    scells.append(NA)
            rows.append([entry["name"], *cells])
            steps_rows.append([entry["name"], *scells])
        lines += _table(["variant", *[f"{b:g} s" for b in budgets]], rows)
        lines += ["", "Steps reached (training clock at the evaluation):", ""]
        lines += _table(["variant", *[f"{b:g} s" for b in budgets]], steps_rows)
        lines.append("")
    if st["steps"]:
        lines += [f"## PSNR at each step checkpoint ({subset_txt})", ""]
        rows = []
        for entry in report["variants"]:
            cells = []
            for s in st["steps"]:
                e = _trigger_eval(entry, "step", s)
                mark = "*" if e is not None and e["shrunk"] else ""
                cells.append(NA if e is None else
                             f"{_f('.2f')(e['curve'].get('psnr'))}{mark} ({e['train_seconds']:.1f} s)")
            rows.append([entry["name"], *cells])
        lines += _table(["variant", *[str(s) for s in st["steps"]]], rows)
        lines.append("")
    notes = []
    if any_missed:
        notes.append("† budget not reached: the variant hit max_steps first; the value is its final state.")
    if any(e["shrunk"] for en in report["variants"] for e in en["evaluations"]):
        notes.append("\\* evaluated on fewer images than planned, to keep the evaluation overhead within "
                     f"{st['max_overhead']:.0%} of the largest budget.")
    lines += [*notes, *([""] if notes else [])]

    # every evaluation
    lines += ["## All evaluations", ""]
    rows = []
    for entry in report["variants"]:
        for e in entry["evaluations"]:
            at = ", ".join(("budget " if t["kind"] == "budget" else "step ") + f"{t['value']:g}"
                           for t in e["triggers"]) or "end"
            rows.append([entry["name"], at + (" (final)" if e["final"] else ""), str(e["step"]),
                         f"{e['train_seconds']:.1f}", _f(".2f")(e.get("psnr")), _f(".2f")(e["curve"].get("psnr")),
                         _f(".4f")(e.get("ssim")), _f(".4f")(e.get("dssim")),
                         _f(".4f")(e.get(lk) if lk else None), _f(".2f")(e["dense_bytes"] / 1e6),
                         _f(".2f")(None if e.get("compressed_bytes") is None else e["compressed_bytes"] / 1e6),
                         _f(".1%")(e.get("sparsity")), str(e["num_images"]) + ("*" if e["shrunk"] else ""),
                         f"{e['eval_seconds']:.1f}"])
    lines += _table(["variant", "at", "step", "train s", "PSNR", "PSNR (curve)", "SSIM", "D-SSIM",
                     f"LPIPS ({lk[6:]})" if lk else "LPIPS", "dense MB", "compressed MB", "sparsity", "images",
                     "eval s"], rows)
    comp_errors = sorted({e["compressed_error"] for en in report["variants"] for e in en["evaluations"]
                          if e.get("compressed_error")})
    if comp_errors:
        lines += ["", "Compressed size unavailable: " + "; ".join(comp_errors)]
    lines.append("")

    lines += seeds.markdown(seeds.seed_summary(report, report.get("baseline")))

    # time accounting
    lines += ["## Time accounting", ""]
    rows = []
    total_train = total_wall = 0.0
    for entry in report["variants"]:
        t = entry["timing"]
        other = t["overhead_seconds"] - t["init_seconds"] - t["eval_seconds"] - t["save_seconds"]
        total_train += t["train_seconds"]
        total_wall += t["wall_seconds"]
        share = f"{t['overhead_seconds'] / budgets[-1]:.1%}" if budgets else NA
        rows.append([entry["name"], str(t["steps"]), f"{t['train_seconds']:.1f}", f"{t['init_seconds']:.1f}",
                     f"{t['eval_seconds']:.1f}", f"{t['save_seconds']:.1f}", f"{max(other, 0.0):.1f}",
                     f"{t['overhead_seconds']:.1f}", share, f"{t['wall_seconds']:.1f}", str(entry["sessions"])])
    lines += _table(["variant", "steps", "train s", "init s", "eval s", "checkpoint s", "other s", "overhead s",
                     "overhead / largest budget", "wall s", "sessions"], rows)
    lines.append("")
    lines.append(f"Total: {total_train:.1f} s of training, {total_wall:.1f} s wall over the variants, "
                 f"{report['wall_seconds']:.1f} s for the whole command"
                 + (f"; budget sum {len(report['variants']) * budgets[-1]:g} s, x1.2 = "
                    f"{1.2 * len(report['variants']) * budgets[-1]:g} s" if budgets else "")
                 + " (a resumed report counts only its last session in the last figure).")
    lines += ["", f"![PSNR against training time]({TIME_PLOT})", "", f"![PSNR against model size]({SIZE_PLOT})", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------ plots
def _figures(report: dict[str, Any]) -> dict[str, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    data = series(report)
    budgets = report["settings"]["budgets"]
    figs = {}

    fig = Figure(figsize=(7, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for name, s in data.items():
        ax.plot(s["time"], s["psnr"], marker="o", label=name)
    for b in budgets:
        ax.axvline(b, color="0.8", linestyle=":", linewidth=1, zorder=0)
    times = [t for s in data.values() for t in s["time"] if t > 0]
    if times and max(times) / min(times) > 20:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.set_xlabel("training time (s, evaluation excluded)")
    ax.set_ylabel("test PSNR (dB, curve subset)")
    ax.set_title(f"{report['scene']['name']}: PSNR against training time")
    ax.grid(True, alpha=0.3)
    if data:
        ax.legend(fontsize=8)
    fig.tight_layout()
    figs[TIME_PLOT] = fig

    fig = Figure(figsize=(7, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for name, s in data.items():
        (line,) = ax.plot(s["dense_mb"], s["psnr"], marker="o", label=f"{name} (dense)")
        if s["psnr"]:  # the final state, larger
            ax.plot(s["dense_mb"][-1:], s["psnr"][-1:], marker="o", markersize=10, color=line.get_color())
        if "compressed_mb" in s:
            ax.plot(s["compressed_mb"], s["compressed_psnr"], marker="s", linestyle="--", color=line.get_color(),
                    label=f"{name} (compressed)")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("model size (MB, 1 MB = 10^6 bytes)")
    ax.set_ylabel("test PSNR (dB, curve subset)")
    ax.set_title(f"{report['scene']['name']}: PSNR against model size")
    ax.grid(True, alpha=0.3)
    if data:
        ax.legend(fontsize=8)
    fig.tight_layout()
    figs[SIZE_PLOT] = fig
    return figs


def figures(report: dict[str, Any]) -> dict[str, Any]:
    """The plots as matplotlib Figures keyed by file name (Agg canvas; no pyplot, no global backend change)."""
    return _figures(report)


def render_report(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write report.md and the PNG plots for ``report`` into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    paths = [out_dir / MD_FILE]
    # everything is rendered before anything is written: a report that fails to render replaces no file
    markdown, figs = render_markdown(report), figures(report)
    atomic_write_text(paths[0], markdown)
    for name, fig in figs.items():
        path = out_dir / name
        atomic_write(path, lambda fh, f=fig: f.savefig(fh, format="png", metadata={"Software": None}))
        paths.append(path)
    return paths
