"""One row per video diagnostic (the ``summary.json`` that ``diag_video.py --run RUN --output DIR`` writes): the test
PSNR, its moving / static split, the static pixels' median expected depth and its spread over time, and the range of
the training cameras' PSNR; then the Pearson correlation between the static pixels' PSNR and their median depth over
the rows. Used for "Video rigs: the wall's two depths" in BENCHMARKS.md.

    python benchmarks/diag_video_table.py DIR [DIR ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402


def row(summary: dict) -> dict[str, float]:
    """The figures of one diagnostic's summary.json."""
    regions, static = summary["test_psnr_by_region"], summary["test_static_depth_time_std"]
    train = list(summary["train_psnr_per_camera"].values())
    return {"test": summary["test_psnr_mean"], "moving": regions["moving"], "static": regions["static"],
            "depth": static["median_depth"], "depth_std": static["mean"], "train_min": min(train),
            "train_max": max(train)}


def static_depth_correlation(rows: list[dict[str, float]]) -> float | None:
    """Pearson r between the static pixels' PSNR and their median depth (None for fewer than two rows)."""
    if len(rows) < 2:
        return None
    return statistics.correlation([r["static"] for r in rows], [r["depth"] for r in rows])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", type=Path, help="output folders of diag_video.py")
    args = ap.parse_args()
    missing = [str(d) for d in args.dirs if not (d / "summary.json").is_file()]
    if missing:
        ap.error(f"no summary.json (not an output folder of diag_video.py): {', '.join(missing)}")
    rows = [row(json.loads((d / "summary.json").read_text())) for d in args.dirs]
    headers = ["diagnostic", "test PSNR", "moving pixels", "static pixels", "static depth (median)",
               "its std over time", "training cameras"]
    print(benchlib.markdown_table(headers, [
        [d.name, f"{r['test']:.2f}", f"{r['moving']:.2f}", f"{r['static']:.2f}", f"{r['depth']:.2f}",
         f"{r['depth_std']:.3f}", f"{r['train_min']:.2f}-{r['train_max']:.2f}"] for d, r in zip(args.dirs, rows)]))
    r = static_depth_correlation(rows)
    if r is not None:
        print(f"\nPearson r (static pixels' PSNR, median depth) over {len(rows)} diagnostics: {r:.2f}")


if __name__ == "__main__":
    main()
