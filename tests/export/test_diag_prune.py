"""The pruning diagnostic (benchmarks/diag_prune.py): its magnitude thresholds keep exactly the asked fraction,
and the masks it attaches are DaReNeRF-S's (the decoded planes and the model file follow them)."""

import torch

from darenerf_plugin.planes.dare import DarePlaneConfig, DarePlanes


def test_thresholds_keep_the_largest_magnitudes_globally_or_per_tensor(load_benchmark):
    diag = load_benchmark("diag_prune")
    a = torch.tensor([1.0, -8.0, 3.0, 0.5])
    b = torch.tensor([-2.0, 7.0, 0.1, 6.0])
    # global, keep 3 of 8: |-8|, 7, 6 -> the threshold is the third largest magnitude, in both tensors
    assert diag.thresholds([a, b], 3 / 8, "global") == [6.0, 6.0]
    # per tensor, keep half of each: the second largest magnitude of each
    assert diag.thresholds([a, b], 0.5, "per-tensor") == [3.0, 6.0]
    assert diag.thresholds([a, b], 1.0, "global") == [-1.0, -1.0]  # everything kept


def test_attached_masks_prune_what_the_threshold_says_and_decode_as_darenerf_s(load_benchmark):
    diag = load_benchmark("diag_prune")
    torch.manual_seed(0)
    planes = DarePlanes(DarePlaneConfig(), [torch.randn(1, 2, 8, 8), torch.randn(1, 2, 8, 4)])
    tensors = diag.coefficient_tensors(planes)
    with torch.no_grad():
        full = [p.clone() for p in planes.decode()]
        diag.attach_masks(planes, diag.thresholds(tensors, 1.0, "global"))
        assert all(torch.equal(x, y) for x, y in zip(planes.decode(), full))  # keep all: the same planes
        thr = diag.thresholds(tensors, 0.25, "global")
        diag.attach_masks(planes, thr)
        kept = planes.kept_count()
        assert kept == round(0.25 * planes.num_coefficients())
        # the masks line up with the coefficients: decoding the masked model equals decoding zeroed coefficients
        masked = [p.clone() for p in planes.decode()]
        ref = DarePlanes(DarePlaneConfig(), [torch.zeros(1, 2, 8, 8), torch.zeros(1, 2, 8, 4)])
        for dst, src in zip(diag.coefficient_tensors(ref), tensors):
            dst.copy_(torch.where(src.abs() >= thr[0], src, torch.zeros(())))
        assert all(torch.allclose(x, y, atol=1e-6) for x, y in zip(masked, ref.decode()))
        n_low = len(planes.lowpass)
        low_kept = sum(int((t.abs() >= thr[0]).sum()) for t in tensors[:n_low])
        assert diag.lowpass_kept(planes) == low_kept / sum(t.numel() for t in tensors[:n_low])
