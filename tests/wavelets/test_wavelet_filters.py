"""Filter banks: the embedded literals equal the reference's coefficient files, names are validated, tensors cached."""

from __future__ import annotations

import math

import pytest
import torch

from darenerf_plugin.wavelets import BIORT_NAMES, QSHIFT_NAMES, get_biort, get_qshift
from darenerf_plugin.wavelets import filters


def test_names_match_typed_literals() -> None:
    assert BIORT_NAMES == ("near_sym_a", "near_sym_b", "antonini", "legall")
    assert QSHIFT_NAMES == ("qshift_a", "qshift_b", "qshift_c", "qshift_d")
    assert filters.DEFAULT_BIORT == "near_sym_a" and filters.DEFAULT_QSHIFT == "qshift_a"


@pytest.mark.parametrize("name", BIORT_NAMES)
def test_biort_literals_equal_reference_files(name: str) -> None:
    coeffs = pytest.importorskip("dtcwt.coeffs")
    ref = coeffs.biort(name)
    ours = get_biort(name, torch.float64)
    for key, arr in zip(("h0o", "g0o", "h1o", "g1o"), ref):
        assert getattr(ours, key).tolist() == arr.ravel().tolist(), key  # bit for bit


@pytest.mark.parametrize("name", QSHIFT_NAMES)
def test_qshift_literals_equal_reference_files(name: str) -> None:
    coeffs = pytest.importorskip("dtcwt.coeffs")
    ref = coeffs.qshift(name)
    ours = get_qshift(name, torch.float64)
    for key, arr in zip(("h0a", "h0b", "g0a", "g0b", "h1a", "h1b", "g1a", "g1b"), ref):
        assert getattr(ours, key).tolist() == arr.ravel().tolist(), key


@pytest.mark.parametrize("name", BIORT_NAMES)
def test_biort_structure(name: str) -> None:
    f = get_biort(name, torch.float64)
    taps = {"near_sym_a": (5, 7), "near_sym_b": (13, 19), "antonini": (9, 7), "legall": (5, 3)}[name]
    assert (f.h0o.numel(), f.h1o.numel()) == taps
    assert abs(float(f.h0o.sum()) - 1) < 1e-14 and abs(float(f.g0o.sum()) - 1) < 1e-14  # DC gain 1
    assert abs(float(f.h1o.sum())) < 1e-14 and abs(float(f.g1o.sum())) < 1e-14
    for t in f:  # symmetric (the level-1 adjoint identity relies on it); antonini's stored taps to 5e-15
        assert torch.allclose(t, t.flip(0), rtol=0, atol=5e-15)


@pytest.mark.parametrize("name", QSHIFT_NAMES)
def test_qshift_structure(name: str) -> None:
    f = get_qshift(name, torch.float64)
    assert torch.equal(f.h0b, f.h0a.flip(0)) and torch.equal(f.h1b, f.h1a.flip(0))  # tree b = reversed tree a
    assert torch.equal(f.g0a, f.h0b) and torch.equal(f.g0b, f.h0a)  # orthonormal: synthesis = reversed analysis
    assert abs(float(f.h0a.sum()) - math.sqrt(2)) < 1e-10
    assert abs(float((f.h0a**2).sum()) - 1) < 1e-6


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="unknown biort filter 'farras'.*near_sym_a, near_sym_b, antonini, legall"):
        get_biort("farras")
    with pytest.raises(ValueError, match="unknown qshift filter 'qshift_06'.*qshift_a, qshift_b, qshift_c, qshift_d"):
        get_qshift("qshift_06")


def test_cached_per_dtype_and_device() -> None:
    a = get_biort("near_sym_b", torch.float32)
    assert a is get_biort("near_sym_b", torch.float32, "cpu")
    b = get_biort("near_sym_b", torch.float64)
    assert a.h0o.dtype == torch.float32 and b.h0o.dtype == torch.float64
    assert get_qshift("qshift_c").h0a.device.type == "cpu"
    assert filters.biort_coeffs("legall")["h0o"] == (-0.125, 0.25, 0.75, 0.25, -0.125)
