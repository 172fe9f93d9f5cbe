"""Training PSNR of two runs compared over windows of steps, from their metrics.jsonl (the logged batch PSNR):
the mean per window for each and the difference A - B. Used for "where the fitting deficit starts" in
BENCHMARKS.md.

    python benchmarks/compare_train_psnr.py RUN_A RUN_B --windows 50-200 250-450 500-950 1000-1200
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import logged  # noqa: E402


def window_means(a: dict[int, float], b: dict[int, float], lo: int, hi: int) -> tuple[float, float, int] | None:
    """Means over the steps in [lo, hi] that both runs logged (None when there are none)."""
    steps = [s for s in a if lo <= s <= hi and s in b]
    if not steps:
        return None
    return statistics.mean(a[s] for s in steps), statistics.mean(b[s] for s in steps), len(steps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    ap.add_argument("--windows", nargs="+", default=["50-200", "250-450", "500-950", "1000-1200"],
                    help="step windows LO-HI (inclusive)")
    ap.add_argument("--key", default="train_psnr", help="the logged scalar")
    args = ap.parse_args()
    a, b = logged(args.run_a, args.key), logged(args.run_b, args.key)
    print(f"| steps | {args.run_a.name} | {args.run_b.name} | difference | logged steps |")
    print("|---|---:|---:|---:|---:|")
    for w in args.windows:
        lo, hi = (int(x) for x in w.split("-"))
        m = window_means(a, b, lo, hi)
        if m is None:
            print(f"| {w} | - | - | - | 0 |")
        else:
            print(f"| {w} | {m[0]:.2f} | {m[1]:.2f} | {m[0] - m[1]:+.2f} | {m[2]} |")


if __name__ == "__main__":
    main()
