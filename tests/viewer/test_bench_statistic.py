"""The viewer benchmark's block statistic: a drift of the step time is not counted as the viewer's cost."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_viewer")


def _blocks(n_steps: int, block: int, first: int = 41):
    steps = np.arange(first, first + n_steps)
    blocks = steps // block
    return blocks, blocks % 2 == 1


def test_linear_drift_is_not_a_slowdown(bench):
    blocks, on = _blocks(96, 8)
    gaps = np.linspace(0.7, 0.4, 96)  # steps getting faster as training goes on, no hook effect at all
    ratios, slowdown = bench.block_slowdown(gaps, blocks, on, 8, set())
    assert len(ratios) == 5  # complete A B A triples only
    assert slowdown == pytest.approx(0.0, abs=1e-12)
    # the comparison with the block before only would call the drift a 5 % speed-up
    prev = [gaps[blocks == b].mean() / gaps[blocks == b - 1].mean() for b in sorted(set(blocks[on])) if b - 1 in blocks]
    assert np.mean(prev) - 1 < -0.04


def test_hook_cost_is_measured_and_events_are_left_out(bench):
    blocks, on = _blocks(96, 8)
    gaps = np.full(96, 0.5)
    gaps[on] += 0.05  # the hook adds 10 % to each step of its blocks
    event = int(blocks[40])
    gaps[40] = 5.0  # an upsampling step
    ratios, slowdown = bench.block_slowdown(gaps, blocks, on, 8, {event})
    assert slowdown == pytest.approx(0.10)
    assert all(r == pytest.approx(1.10) for r in ratios)
    assert len(ratios) < 5  # the triples around the event are gone
