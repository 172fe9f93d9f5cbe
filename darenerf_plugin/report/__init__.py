"""The accuracy-time-size report: train methods or ablation variants under the same wall-clock budgets, evaluate
them at budget and step checkpoints, and render report.json into tables and plots (``darenerf-report``).

* :mod:`.edits`: typed config edits (wavelet levels, level-1 filters, mask weight, training fraction).
* :mod:`.modes`: report modes (compare, equal-time and the paper's ablations) and the baseline lookup.
* :mod:`.runner`: the budget clock, checkpoint evaluations, the overhead allowance and resume.
* :mod:`.remeasure`: a stored entry's model-file sizes brought to today's file settings from its checkpoints.
* :mod:`.evaluation`: test metrics of a live model and model sizes.
* :mod:`.render`: report.json -> report.md + PNG plots (the only renderer).
"""

from darenerf_plugin.report.modes import MODES, Mode, ModeContext, Variant, baseline_for, build_variants
from darenerf_plugin.report.render import render_report, series
from darenerf_plugin.report.runner import ReportSettings, run_report

__all__ = ["MODES", "Mode", "ModeContext", "ReportSettings", "Variant", "baseline_for", "build_variants",
           "render_report", "run_report", "series"]
