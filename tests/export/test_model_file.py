"""The compressed model file on real models: a trained DaReNeRF-S run (masks that prune), DaRe planes without
masks and dense planes round-trip within the quantisation bound, render like the fp32 model, are smaller than
it; the CLI reports the sizes; corrupt files fail clearly and loading never unpickles."""

import dataclasses
import json
import math
import pickle
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.launch import build_config
from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.engine.pipeline import Pipeline
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.export import ExportOptions, load_model_file, read_model_file, write_model_file
from darenerf_plugin.engine.evaluate import evaluate_images
from darenerf_plugin.export.evaluation import compressed_results
from darenerf_plugin.utils.sizes import dense_model_bytes, parameter_bytes
from darenerf_plugin.export import model_file
from darenerf_plugin.export.model_file import (
    MAGIC,
    PREAMBLE,
    best_bit_order,
    decode_model,
    encode_model,
    network_keys,
    summarize,
)

# few components and a 16^3 grid keep training and decoding cheap on 2 CPU cores; planes of unit scale (instead
# of 0.1) and density shift 0 (instead of -10) make the barely trained field opaque and its colours vary, so its
# renders depend on the coefficients
SMALL = ["--model.field.density-components", "2", "2", "2", "--model.field.app-components", "4", "4", "4",
         "--model.field.init-scale", "1.0", "--model.field.density-shift", "0"]


def micro_config(method, scene, out=None):
    cfg = build_config(method, ["--data", str(scene), *SMALL])
    cfg.output_dir = out
    cfg.max_steps = 3
    cfg.datamanager.batch_size = 64
    cfg.eval_images = 0
    cfg.log_every = 1
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=16**3, upsample_steps=(),
                                         time_init=4, time_final=4)
    # one occupancy update, so the boolean occupancy grid is a real 16^3 grid in the file
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=(2,), num_times=2, shrink_box=False)
    return cfg


def build_model(method, scene, seed=0):
    torch.manual_seed(seed)
    return Pipeline(micro_config(method, scene), torch.device("cpu"), training=False).model


@pytest.fixture
def masked_run(dynamic_scene, tmp_path) -> Path:
    """A darenerf-s run trained 3 steps whose masks then prune every coefficient below its tensor's median
    magnitude (3 steps of lambda_m = 1e-11 would not prune anything)."""
    run = Trainer(micro_config("darenerf-s", dynamic_scene, tmp_path / "run"), quiet=True).train()
    path = ckpt.latest_checkpoint(run)
    data = torch.load(path, weights_only=True)
    state = data["model"]
    for key in [k for k in state if "_mask." in k]:
        coef = state[key.replace("_mask.", ".")]
        state[key] = torch.where(coef.abs() < coef.abs().median(), torch.tensor(-1.0), state[key])
    torch.save(data, path)
    return run


def masked_values(model) -> dict[str, torch.Tensor]:
    """The model's coefficients as the straight-through mask applies them (0 where pruned)."""
    state = model.state_dict()
    return {k: v * (state[k.replace(".lowpass.", ".lowpass_mask.").replace(".highpass.", ".highpass_mask.")] >= 0)
            for k, v in state.items() if ".lowpass." in k or ".highpass." in k}


def assert_round_trip(model, header, state):
    """Every tensor of ``model`` is rebuilt: quantised ones within scale / 2 (+ half an ulp), fp16 networks as
    their fp16 rounding, the rest exactly."""
    ref = model.state_dict()
    assert set(state) == set(ref)
    masked = masked_values(model) if any(".lowpass_mask." in k for k in ref) else {}
    networks = network_keys(model)
    quantized = 0
    for e in header["tensors"]:
        got, want = state[e["key"]], ref[e["key"]].cpu()
        if e["kind"] == "raw" and e["dtype"] == "float16":
            assert e["key"] in networks and want.dtype == torch.float32, e["key"]
            assert got.shape == want.shape and torch.equal(got, want.half()), e["key"]
            continue
        assert got.shape == want.shape and got.dtype == want.dtype, e["key"]
        if e["kind"] != "quantized":
            assert torch.equal(got, want), e["key"]
            continue
        quantized += 1
        want = masked.get(e["key"], want).double()
        bound = e["scale"] / 2 + np.spacing(want.abs().numpy().astype(np.float32)) / 2
        assert ((got.double() - want).abs().numpy() <= bound + 1e-12).all(), e["key"]
        if e["mask"] is not None:
            assert torch.equal(state[e["mask"]["key"]] >= 0, ref[e["mask"]["key"]].cpu() >= 0)
            assert not got[state[e["mask"]["key"]] < 0].any()  # pruned coefficients are exactly 0
    assert quantized > 0


def render_image(loaded, i=0):
    batch, _ = loaded.pipeline.datamanager.eval_image(i)
    return loaded.pipeline.model.render(batch)["rgb"]


def test_darenerf_s_dense_size_is_darenerfs_and_leaves_its_mask_logits_out(dynamic_scene):
    """The reference of every compression ratio: DaReNeRF-S's dense size is that of the DaReNeRF it compresses
    (same planes, same MLP), not that plus one fp32 logit per coefficient, which training alone needs."""
    dare, dare_s = build_model("darenerf", dynamic_scene), build_model("darenerf-s", dynamic_scene)
    logits = dare_s.field.planes.mask_logits()
    n = dare_s.field.planes.num_coefficients()
    assert sum(m.numel() for m in logits) == n > 0
    assert dense_model_bytes(dare_s) == dense_model_bytes(dare) == parameter_bytes(dare)
    assert parameter_bytes(dare_s) == dense_model_bytes(dare_s) + 4 * n
    data, header = encode_model(dare_s)
    assert summarize(dare_s, data, header).dense_bytes == parameter_bytes(dare)


# ----------------------------------------------------------------------------------------------- DaReNeRF-S run
def test_masked_run_round_trips_and_renders_like_the_fp32_model(masked_run, tmp_path):
    loaded = load_run(masked_run, device="cpu")
    model = loaded.pipeline.model
    logits = model.field.planes.mask_logits()
    kept = sum(int((m >= 0).sum()) for m in logits) / sum(m.numel() for m in logits)
    assert 0.45 < kept < 0.55  # the median split

    summary = write_model_file(model, tmp_path / "m.drnf", method="darenerf-s", step=loaded.step)
    assert summary.file_bytes == (tmp_path / "m.drnf").stat().st_size
    assert summary.masked and summary.kept_fraction == pytest.approx(kept, abs=1e-12)
    assert summary.coefficients == model.field.planes.num_coefficients()
    # at most 1 byte per kept coefficient; the bits are the masks (a median split of near-random coefficients is
    # incompressible: 1 bit each) and the 16^3 occupancy grid, plus the xz container's few dozen bytes
    assert summary.kept == round(kept * summary.coefficients)
    assert summary.section_bytes["values"] <= summary.kept
    assert summary.section_bytes["bits"] <= (summary.coefficients + 16**3) / 8 + 100
    # this micro model is mostly its fp32 colour MLP ("raw"); the planes shrink from 4 bytes per coefficient
    # to about half a byte (half kept at 8 bits, plus the header)
    assert summary.file_bytes < summary.dense_bytes
    assert summary.file_bytes - summary.section_bytes["raw"] < 0.25 * 4 * summary.coefficients

    mf = read_model_file(tmp_path / "m.drnf")
    assert mf.header["method"] == "darenerf-s" and mf.header["step"] == 3 and mf.header["planes"] == "DarePlanes"
    assert mf.state["occupancy.grid"].shape == (16, 16, 16) and mf.state["occupancy.grid"].dtype == torch.bool
    assert_round_trip(model, mf.header, mf.state)

    # darenerf-eval's helper measures the reloaded model (rendered again: 8-bit planes differ), then puts the
    # fp32 parameters back
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ref = evaluate_images(model, loaded.pipeline.datamanager, None, ("psnr",))
    res = compressed_results(loaded, tmp_path / "eval.drnf", ref)
    assert res["model_bytes_compressed"] == (tmp_path / "eval.drnf").stat().st_size
    assert res["mask_kept_fraction"] == summary.kept_fraction and math.isfinite(res["psnr_compressed"])
    assert res["compressed_rendered"] and res["psnr_compressed"] != ref.means()["psnr"]
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())

    # render: the fp32 model vs the model reloaded from 8-bit and from 16-bit files with fp32 networks. The only
    # difference is the coefficient quantisation, so the render error shrinks with the step (~2^-8 -> ~2^-16);
    # the default file (fp16 networks) renders within the 8-bit planes' error
    rgb32 = render_image(loaded)
    for bits in (8, 16):
        write_model_file(model, tmp_path / f"m{bits}.drnf", options=ExportOptions(
            bits=bits, lowpass_bits=None, highpass_bits=None, network_bits=32))
    errors = {}
    for name in ("m8", "m16", "m"):
        load_model_file(model, tmp_path / f"{name}.drnf", method="darenerf-s")
        errors[name] = (render_image(loaded) - rgb32).abs().max().item()
    assert errors["m8"] < 2e-3 and errors["m16"] < 1e-5 and errors["m16"] < errors["m8"] / 20
    assert errors["m"] < 8e-3  # lowpass 6 / highpass 5 bits: steps 4x / 8x the 8-bit one


def test_export_and_eval_clis_report_size_kept_fraction_and_compressed_psnr(masked_run, capsys):
    from darenerf_plugin.cli import evaluate as eval_cli
    from darenerf_plugin.cli import export as export_cli

    out = export_cli.main(export_cli.ExportArgs(run=masked_run))
    assert out == masked_run / "model.drnf" and out.stat().st_size > 0
    assert "kept 5" in capsys.readouterr().out  # "kept 5x.xx% of N coefficients"

    exported = out.stat().st_size
    out.unlink()

    # without --compressed: DaReNeRF-S reports its compressed size (encoded in memory), writes no model file and
    # renders nothing twice
    eval_cli.main(eval_cli.EvalArgs(run=masked_run))
    r = json.loads((masked_run / "eval.json").read_text())["results"]
    assert not out.exists() and "psnr_compressed" not in r
    assert r["model_bytes_compressed"] == exported < r["model_bytes_dense"]
    assert 0.45 < r["mask_kept_fraction"] < 0.55
    settings_in_memory = r["model_file"]

    eval_cli.main(eval_cli.EvalArgs(run=masked_run, compressed=True))
    r = json.loads((masked_run / "eval.json").read_text())["results"]
    assert r["model_bytes_compressed"] == out.stat().st_size == exported
    assert 0.45 < r["mask_kept_fraction"] < 0.55
    # the JSON says how the file was written: the header's version and the bits of its quantised entries
    header = read_model_file(out).header
    bits = {e["bits"] for e in header["tensors"] if e["kind"] == "quantized"}
    assert r["model_file"]["version"] == header["version"] == 2
    assert (r["model_file"]["lowpass_bits"], r["model_file"]["highpass_bits"]) == (6, 5)
    assert {6, 5} <= bits <= {6, 5, r["model_file"]["bits"]}  # dense lines, if any, at ``bits``
    assert r["model_file"] == settings_in_memory
    assert math.isfinite(r["psnr_compressed"]) and abs(r["psnr_compressed"] - r["psnr"]) < 0.05


def test_compressed_model_with_identical_planes_is_not_rendered_again(masked_run, tmp_path, monkeypatch):
    """Where the rebuilt model decodes to the same planes as the fp32 one, its PSNR is the fp32 evaluation's."""
    from darenerf_plugin.export import evaluation as export_eval

    loaded = load_run(masked_run, device="cpu")
    model = loaded.pipeline.model
    ref = evaluate_images(model, loaded.pipeline.datamanager, None, ("psnr",))
    lossless = {k: v.clone() for k, v in model.state_dict().items()}
    monkeypatch.setattr(export_eval, "decode_model", lambda data, source: ({}, lossless))
    renders = []
    monkeypatch.setattr(export_eval, "evaluate_images", lambda *a, **k: renders.append(1))
    res = compressed_results(loaded, tmp_path / "m.drnf", ref)
    assert not renders and not res["compressed_rendered"] and res["psnr_compressed"] == ref.means()["psnr"]
    # the same planes with fp16-rounded networks (what a default file holds) render differently: rendered again
    net = next(k for k in network_keys(model) if "mlp" in k)
    rounded = dict(lossless, **{net: lossless[net].half().float()})
    assert not torch.equal(rounded[net], lossless[net])
    monkeypatch.setattr(export_eval, "decode_model", lambda data, source: ({}, rounded))
    monkeypatch.setattr(export_eval, "evaluate_images", lambda *a, **k: renders.append(1) or ref)
    res = compressed_results(loaded, tmp_path / "m2.drnf", ref)
    assert renders == [1] and res["compressed_rendered"]


# ----------------------------------------------------------------------------------------------- other planes
@pytest.mark.parametrize("method,kind,planes", [("darenerf", "static", "DarePlanes"),
                                                ("hexplane", "dynamic", "DensePlanes"),
                                                ("tensorf", "static", "DensePlanes")])
def test_unmasked_and_dense_planes_round_trip(method, kind, planes, static_scene, dynamic_scene, tmp_path):
    model = build_model(method, static_scene if kind == "static" else dynamic_scene)
    summary = write_model_file(model, tmp_path / "m.drnf", method=method)
    assert not summary.masked and summary.kept == summary.coefficients > 0 and summary.kept_fraction == 1.0
    # 8 of 32 bits per coefficient and line value (the networks, "raw", and the JSON header dominate these
    # micro models)
    assert summary.file_bytes < summary.dense_bytes
    line_values = sum(p.numel() for p in model.field.lines.parameters()) if kind == "static" else 0
    assert summary.decoded_bytes["values"] == summary.coefficients + line_values
    assert summary.section_bytes["values"] <= summary.decoded_bytes["values"]
    mf = read_model_file(tmp_path / "m.drnf")
    assert mf.header["planes"] == planes
    assert all(e["mask"] is None for e in mf.header["tensors"] if e["kind"] == "quantized")
    assert_round_trip(model, mf.header, mf.state)
    # the lines of a static scene are grid values: quantised like the planes, and not counted as plane
    # coefficients; the networks are fp16
    lines = [e for e in mf.header["tensors"] if ".lines." in e["key"]]
    assert ({e["kind"] for e in lines} == {"quantized"}) if kind == "static" else not lines
    assert summary.coefficients == sum(p.numel() for p in model.field.planes.parameters())
    raw = {e["key"]: e["dtype"] for e in mf.header["tensors"] if e["kind"] == "raw"}
    assert {raw[k] for k in network_keys(model)} == {"float16"} and raw["aabb"] == "float32"

    # loads into a model built with another seed (other parameters, same shapes) and makes it equal
    other = build_model(method, static_scene if kind == "static" else dynamic_scene, seed=1)
    load_model_file(other, tmp_path / "m.drnf", method=method)
    for k, v in other.state_dict().items():
        assert torch.equal(v, mf.state[k]), k


def test_loading_into_another_model_or_method_is_a_config_error(dynamic_scene, tmp_path):
    write_model_file(build_model("hexplane", dynamic_scene), tmp_path / "hex.drnf", method="hexplane")
    dare = build_model("darenerf", dynamic_scene)
    with pytest.raises(ConfigError, match=r"hex\.drnf.*does not match"):
        load_model_file(dare, tmp_path / "hex.drnf")
    with pytest.raises(ConfigError, match=r"hex\.drnf.*'hexplane' model, the run is 'darenerf'"):
        load_model_file(dare, tmp_path / "hex.drnf", method="darenerf")


# ----------------------------------------------------------------------------------------------- robustness
@pytest.fixture
def masked_file(dynamic_scene, tmp_path) -> tuple[Path, bytes]:
    model = build_model("darenerf-s", dynamic_scene)
    with torch.no_grad():
        for m in model.field.planes.mask_logits():
            m.copy_(torch.randn_like(m))
    data, _ = encode_model(model, method="darenerf-s")
    path = tmp_path / "model.drnf"
    path.write_bytes(data)
    return path, data


def _rewrite_header(data: bytes, edit) -> bytes:
    """Re-encode the file with an edited (but well-formed, CRC-correct) header."""
    _, version, hlen, _ = PREAMBLE.unpack(data[:PREAMBLE.size])
    header = json.loads(data[PREAMBLE.size:PREAMBLE.size + hlen])
    edit(header)
    head = json.dumps(header).encode()
    return PREAMBLE.pack(MAGIC, version, len(head), zlib.crc32(head)) + head + data[PREAMBLE.size + hlen:]


def test_truncated_and_corrupt_files_are_config_errors_naming_the_file(masked_file, tmp_path):
    path, data = masked_file
    hlen = PREAMBLE.unpack(data[:PREAMBLE.size])[2]
    bad = tmp_path / "bad.drnf"
    cases = {
        "empty": (b"", "bad magic"),
        "magic only": (data[:8], "bad magic"),
        "in the header": (data[:PREAMBLE.size + hlen // 2], "truncated"),
        "in the sections": (data[:-100], "truncated: expected"),
        "trailing": (data + b"\0", "trailing bytes"),
        "magic": (b"PK\x03\x04" + data[4:], "bad magic"),
        "version": (data[:8] + (3).to_bytes(4, "little") + data[12:], "version 3 is not supported"),
        "order": (_rewrite_header(data, lambda h: next(e for e in h["tensors"] if e["kind"] == "bool")
                                  .update(order=[0, 0, 1])), "not a permutation"),
        "header byte": (data[:PREAMBLE.size + 5] + b"#" + data[PREAMBLE.size + 6:], "header CRC"),
        "section byte": (data[:-50] + bytes([data[-50] ^ 1]) + data[-49:], "CRC mismatch"),
        "offset": (_rewrite_header(data, lambda h: h["tensors"][-1].update(offset=10**9)), "outside section"),
        "count": (_rewrite_header(data, lambda h: next(e for e in h["tensors"] if e.get("mask")).update(count=1)),
                  "the mask keeps"),
        # well-formed JSON of the wrong structure: named by entry and field, one line
        "key type": (_rewrite_header(data, lambda h: h["tensors"][0].update(key=5)), "header tensor 0: 'key'"),
        "duplicate key": (_rewrite_header(data, lambda h: h["tensors"].append(dict(h["tensors"][0]))),
                          "not used by another tensor"),
        "bits": (_rewrite_header(data, lambda h: next(e for e in h["tensors"] if e.get("mask")).update(bits=17)),
                 "'bits' must be an integer in 1..16"),
        "scale": (_rewrite_header(data, lambda h: next(e for e in h["tensors"] if e.get("mask"))
                                  .update(scale=float("nan"))), "'minimum' and 'scale' must be finite"),
        "mask entry": (_rewrite_header(data, lambda h: next(e for e in h["tensors"] if e.get("mask"))
                                       .update(mask=[1])), "'mask' must be null or an object"),
        "section length": (_rewrite_header(data, lambda h: h["sections"][0].update(length="12")),
                           "'length' must be a non-negative integer"),
    }
    for name, (content, needle) in cases.items():
        bad.write_bytes(content)
        with pytest.raises(ConfigError) as info:
            read_model_file(bad)
        assert str(bad) in str(info.value) and needle in str(info.value), (name, str(info.value))
        assert "\n" not in str(info.value), name
    with pytest.raises(ConfigError, match="nothere.drnf: cannot read"):
        read_model_file(tmp_path / "nothere.drnf")


def test_reading_and_loading_never_unpickle(masked_file, dynamic_scene, monkeypatch):
    path, data = masked_file
    model = build_model("darenerf-s", dynamic_scene, seed=1)

    def refuse(*args, **kwargs):
        raise AssertionError("the model file loader must not unpickle")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    monkeypatch.setattr(torch, "load", refuse)
    header, state = decode_model(data, source=str(path))
    load_model_file(model, path)
    assert torch.equal(model.field.planes.lowpass[0].detach(), state["field.planes.lowpass.0"])


# ----------------------------------------------------------------------------------------------- layout choices
def occupancy_like(shape=(40, 36, 32), seed=0) -> np.ndarray:
    """A grid constant along its last axis with noise across the other two: packed in C order (last axis fastest)
    its runs are 4-byte groups of equal bits; with the last axis slowest it is one noise slice repeated, which
    lzma's match finder stores once."""
    noise = np.random.default_rng(seed).random(shape[:2]) < 0.5
    return np.repeat(noise[:, :, None], shape[2], axis=2)


def test_bool_buffers_are_packed_in_their_best_axis_order_and_rebuilt_exactly(dynamic_scene):
    import lzma

    grid = occupancy_like()
    order = best_bit_order(grid)
    size = lambda o: len(lzma.compress(np.packbits(grid.transpose(o).ravel()).tobytes(), preset=9))
    assert order != (0, 1, 2) and size(order) < 0.8 * size((0, 1, 2))  # measured 288 against 408 bytes
    # 1-D, small and > 4-D arrays are packed in C order
    assert best_bit_order(np.zeros(100, bool)) == (0,)
    assert best_bit_order(grid[:8, :8, :8]) == (0, 1, 2)
    assert best_bit_order(np.ones((4,) * 6, bool)) == tuple(range(6))

    model = build_model("darenerf-s", dynamic_scene)
    model.occupancy.grid = torch.from_numpy(grid)
    data, header = encode_model(model)
    entry = next(e for e in header["tensors"] if e["key"] == "occupancy.grid")
    assert tuple(entry["order"]) == order
    _, state = decode_model(data)
    assert torch.equal(state["occupancy.grid"], torch.from_numpy(grid))


def test_network_bits_choose_fp32_fp16_or_8_bit_networks(dynamic_scene):
    model = build_model("darenerf", dynamic_scene)
    networks = network_keys(model)
    assert networks and all(k.startswith("field.") and ".planes." not in k for k in networks)
    assert any(".mlp." in k for k in networks)
    files = {}
    for bits in (32, 16, 8):
        data, header = encode_model(model, options=ExportOptions(network_bits=bits))
        _, state = decode_model(data)
        entries = {e["key"]: e for e in header["tensors"]}
        for key in networks:
            want, got = model.state_dict()[key], state[key]
            if bits == 32:
                assert entries[key]["dtype"] == "float32" and torch.equal(got, want)
            elif bits == 16:
                assert entries[key]["dtype"] == "float16" and torch.equal(got, want.half())
            else:
                e = entries[key]
                assert e["kind"] == "quantized" and e["bits"] == 8 and e["mask"] is None
                assert (got - want).abs().max() <= e["scale"] / 2 + 1e-6
        # the networks are never counted as plane coefficients
        assert summarize(model, data, header).coefficients == model.field.planes.num_coefficients()
        files[bits] = len(data)
    assert files[8] < files[16] < files[32]
    with pytest.raises(ValueError, match="network_bits must be one of 8, 16, 32"):
        ExportOptions(network_bits=12)


def test_a_network_tensor_fp16_cannot_hold_stays_fp32(dynamic_scene):
    model = build_model("darenerf", dynamic_scene)
    with torch.no_grad():
        model.field.mlp.net[0].bias[0] = 1e5  # > 65504, the largest fp16
    data, header = encode_model(model)
    entries = {e["key"]: e for e in header["tensors"]}
    assert entries["field.mlp.net.0.bias"]["dtype"] == "float32"
    assert entries["field.mlp.net.0.weight"]["dtype"] == "float16"
    _, state = decode_model(data)
    assert torch.equal(state["field.mlp.net.0.bias"], model.field.mlp.net[0].bias.detach())


def test_version_1_files_are_still_read(dynamic_scene, monkeypatch):
    """Version 1 had no axis order (bool buffers in C order) and fp32 networks; a file of that layout decodes."""
    model = build_model("darenerf-s", dynamic_scene)
    model.occupancy.grid = torch.from_numpy(occupancy_like())
    monkeypatch.setattr(model_file, "VERSION", 1)
    monkeypatch.setattr(model_file, "best_bit_order", lambda t: tuple(range(t.ndim)))
    data, _ = encode_model(model, options=ExportOptions(network_bits=32))
    data = _rewrite_header(data, lambda h: [e.pop("order", None) for e in h["tensors"]])
    assert PREAMBLE.unpack(data[:PREAMBLE.size])[1] == 1
    monkeypatch.undo()
    header, state = decode_model(data)
    assert header["version"] == 1 and all("order" not in e for e in header["tensors"])
    assert torch.equal(state["occupancy.grid"], model.occupancy.grid)
    assert torch.equal(state["field.mlp.net.0.weight"], model.field.mlp.net[0].weight.detach())


@pytest.mark.parametrize("method,kind", [("darenerf", "static"), ("darenerf", "dynamic"), ("tensorf", "static")])
def test_each_role_gets_its_bit_depth(method, kind, static_scene, dynamic_scene):
    """DTCWT lowpass 6 and highpass 5 bits, dense texels and lines 8 (defaults), each overridable."""
    model = build_model(method, static_scene if kind == "static" else dynamic_scene)
    expect = {"lowpass": 6, "highpass": 5, "texels": 8, "lines": 8}
    for options, want in [(ExportOptions(), expect),
                          (ExportOptions(bits=5, lowpass_bits=None, highpass_bits=4),
                           {"lowpass": 5, "highpass": 4, "texels": 5, "lines": 5})]:
        _, header = encode_model(model, options=options)
        got = {}
        for e in header["tensors"]:
            if e["kind"] == "quantized":
                role = ("lines" if ".lines." in e["key"] else "lowpass" if ".lowpass." in e["key"]
                        else "highpass" if ".highpass." in e["key"] else "texels")
                got.setdefault(role, set()).add(e["bits"])
        assert got and all(got[r] == {want[r]} for r in got), got
        assert ("lines" in got) == (kind == "static")
        assert ("texels" in got) == (method == "tensorf")


def test_export_cli_defaults_are_the_export_options():
    """darenerf-export states its defaults itself (it imports the codec lazily, to keep --help fast); they must be
    the library's."""
    from darenerf_plugin.cli.export import ExportArgs

    args, options = ExportArgs(run=Path("run")), ExportOptions()
    for field in dataclasses.fields(ExportOptions):
        assert getattr(args, field.name) == getattr(options, field.name), field.name
