"""Several seeds per variant: expanding a report's variants, and the statistics over seeds.

With ``--seeds 0 1 2`` each variant ``V`` becomes ``V seed=0``, ``V seed=1``, ``V seed=2`` (the same config with
:class:`SetSeed`), trained and evaluated like any other variant. :func:`seed_summary` then gives, per variant and
per evaluation point (each step checkpoint, each budget, the final evaluation), the mean and the sample standard
deviation over seeds (``torch.std_mean``'s default, n - 1, as ns-eval reports spreads), and the *paired*
difference to the baseline: ``V seed=s`` minus ``baseline seed=s`` for every seed both have, then its mean and
spread. Pairing removes what a seed does to both methods alike (the initial planes are drawn from the same
generator state, the ray batches are the same), so the spread of the difference is what says whether a gap is
larger than the noise.
"""

from __future__ import annotations

import math
import re
import statistics
from typing import Any

from darenerf_plugin.errors import ConfigError
from darenerf_plugin.report.edits import SetSeed
from darenerf_plugin.report.modes import Variant

_SEED = re.compile(r"^(?P<base>.*) seed=(?P<seed>-?\d+)$")


def with_seeds(variants: list[Variant], seeds: tuple[int, ...]) -> list[Variant]:
    """Each variant once per seed (variants unchanged when fewer than two seeds are given)."""
    if len(seeds) < 2:
        return list(variants)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds repeats a seed: {list(seeds)}")
    return [Variant(f"{v.name} seed={s}", v.method, tuple(v.edits) + (SetSeed(int(s)),))
            for v in variants for s in seeds]


def split_name(name: str) -> tuple[str, int | None]:
    """``"darenerf 50% seed=3"`` -> ``("darenerf 50%", 3)``; a name without a seed -> ``(name, None)``."""
    m = _SEED.match(name)
    return (m["base"], int(m["seed"])) if m else (name, None)


def paired_name(base: str, method: str, baseline: str) -> str | None:
    """The baseline variant that ``base`` (a variant of ``method``) is compared with: the same name with the method
    replaced (``"darenerf 50%"`` -> ``"hexplane 50%"``); None for the baseline itself."""
    if method == baseline or not (base == method or base.startswith(method + " ")):
        return None
    return baseline + base[len(method):]


def mean_std(values: list[float]) -> dict[str, Any]:
    """Mean, sample standard deviation (n - 1; None for one value) and count of the finite values."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": statistics.fmean(vals), "std": statistics.stdev(vals) if len(vals) > 1 else None,
            "n": len(vals)}


def _points(entry: dict[str, Any]) -> dict[str, float]:
    """PSNR of an entry at each of its evaluation points: ``step N`` and ``budget S`` on the curve subset (the
    same test images at every point and for every variant), ``final`` on the final evaluation's images."""
    out: dict[str, float] = {}
    for e in entry.get("evaluations", []):
        curve = (e.get("curve") or {}).get("psnr")
        for t in e.get("triggers", []):
            if curve is not None and t.get("kind") in ("step", "budget"):
                out[f"{t['kind']} {t['value']:g}"] = float(curve)
        if e.get("final"):
            psnr = e.get("psnr", curve)
            if psnr is not None:
                out["final"] = float(psnr)
    return out


def seed_summary(report: dict[str, Any], baseline: str | None) -> list[dict[str, Any]]:
    """Rows ``{variant, method, point, seeds, psnr: mean_std, diff: mean_std | None, paired_with}`` for every
    variant trained with two or more seeds, at every evaluation point that at least two of its seeds reached."""
    groups: dict[str, dict[int, dict[str, Any]]] = {}
    methods: dict[str, str] = {}
    for entry in report.get("variants", []):
        base, seed = split_name(entry["name"])
        if seed is None:
            continue
        groups.setdefault(base, {})[seed] = entry
        methods[base] = entry["method"]
    rows: list[dict[str, Any]] = []
    for base, by_seed in groups.items():
        if len(by_seed) < 2:
            continue
        points = {s: _points(e) for s, e in by_seed.items()}
        partner = paired_name(base, methods[base], baseline) if baseline else None
        partner_points = ({s: _points(e) for s, e in groups[partner].items()}
                          if partner is not None and partner in groups else {})
        names = sorted({p for ps in points.values() for p in ps}, key=_point_order)
        for point in names:
            seeds = sorted(s for s in points if point in points[s])
            if len(seeds) < 2:
                continue
            paired = [s for s in seeds if point in partner_points.get(s, {})]
            diff = (mean_std([points[s][point] - partner_points[s][point] for s in paired])
                    if len(paired) >= 1 else None)
            rows.append({"variant": base, "method": methods[base], "point": point, "seeds": seeds,
                         "psnr": mean_std([points[s][point] for s in seeds]), "diff": diff,
                         "paired_with": partner if paired else None, "paired_seeds": paired})
    return rows


def _point_order(point: str) -> tuple[int, float]:
    kind, _, value = point.partition(" ")
    return ({"step": 0, "budget": 1, "final": 2}.get(kind, 3), float(value) if value else 0.0)


def format_mean_std(ms: dict[str, Any] | None, signed: bool = False) -> str:
    if not ms or ms["mean"] is None:
        return "-"
    mean = f"{ms['mean']:+.2f}" if signed else f"{ms['mean']:.2f}"
    return mean + (f" ± {ms['std']:.2f}" if ms["std"] is not None else "") + f" (n={ms['n']})"


def markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The "over seeds" table of report.md (empty without multi-seed variants)."""
    if not rows:
        return []
    out = ["## Over seeds", "",
           "PSNR mean ± sample std over seeds; the difference is paired by seed (variant − its baseline, same "
           "seed), then averaged. Step and budget points use the curve subset of test images, `final` the final "
           "evaluation's images.", "",
           "| variant | point | seeds | PSNR | − baseline (paired) | baseline |",
           "|---|---|---|---:|---:|---|"]
    for r in rows:
        out.append(f"| {r['variant']} | {r['point']} | {', '.join(map(str, r['seeds']))} | "
                   f"{format_mean_std(r['psnr'])} | {format_mean_std(r['diff'], signed=True)} | "
                   f"{r['paired_with'] or '-'} |")
    out.append("")
    return out
