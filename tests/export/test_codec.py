"""Byte-level codecs: quantisation (golden values and the scale / 2 bound), bit packing and the section codecs
(round trips on random and structured masks, bounded and checked decoding)."""


import numpy as np
import pytest

from darenerf_plugin.export import codec


# ----------------------------------------------------------------------------------------------- quantisation
def test_quantize_golden_two_bits():
    # 2 bits = 4 levels over [-1, 1]: step 2/3 (float32 0.6666667 >= 2/3, so code 3 reaches 1.0)
    # (x + 1) / (2/3) = 0, 1.2, 2.25, 3  ->  codes 0, 1, 2, 3  ->  -1, -1/3, 1/3, 1
    q = codec.quantize(np.array([-1.0, -0.2, 0.5, 1.0], np.float32), bits=2)
    assert q.codes.dtype == np.uint8 and q.codes.tolist() == [0, 1, 2, 3]
    assert q.minimum == -1.0 and q.scale == float(np.float32(2 / 3))
    np.testing.assert_allclose(codec.dequantize(q.codes, q.minimum, q.scale), [-1, -1 / 3, 1 / 3, 1], atol=1e-7)


def test_quantize_golden_eight_bits_hits_every_code():
    x = np.linspace(-0.5, 0.5, 256, dtype=np.float32)
    q = codec.quantize(x, bits=8)
    assert q.codes.tolist() == list(range(256))
    assert q.minimum == -0.5 and q.scale == pytest.approx(1 / 255, rel=1e-7)


@pytest.mark.parametrize("bits", [2, 8, 12, 16])
@pytest.mark.parametrize("seed", [0, 1])
def test_quantisation_error_is_at_most_half_a_step(bits, seed):
    rng = np.random.default_rng(seed)
    x = (rng.standard_normal(20_000) * 0.3 + 0.05).astype(np.float32)
    x[:3] = [x.min() - 1.7, x.max() + 0.9, 0.0]  # outliers stretch the range as a real lowpass does
    q = codec.quantize(x, bits)
    assert q.codes.dtype == (np.uint8 if bits <= 8 else np.dtype("<u2"))
    assert int(q.codes.max()) == (1 << bits) - 1 and int(q.codes.min()) == 0
    assert np.float32(q.minimum) == q.minimum and np.float32(q.scale) == q.scale  # exactly float32
    err = np.abs(codec.dequantize(q.codes, q.minimum, q.scale).astype(np.float64) - x)
    # scale / 2 from the rounding, plus half an ulp of the float32 result
    assert (err <= q.scale / 2 + np.spacing(np.abs(x)) / 2 + 1e-12).all()
    assert err.max() > 0.4 * q.scale  # and the bound is tight, not vacuous


def test_quantize_constant_and_empty_inputs():
    q = codec.quantize(np.full(5, 0.25, np.float32))
    assert q.scale == 0.0 and q.minimum == 0.25 and not q.codes.any()
    np.testing.assert_array_equal(codec.dequantize(q.codes, q.minimum, q.scale), np.full(5, 0.25, np.float32))
    assert codec.quantize(np.zeros(0, np.float32)).codes.size == 0
    with pytest.raises(ValueError, match="non-finite"):
        codec.quantize(np.array([0.0, np.nan], np.float32))
    with pytest.raises(ValueError, match="bits"):
        codec.quantize(np.zeros(3, np.float32), bits=17)


# ----------------------------------------------------------------------------------------------- bit packing
def _structured_mask(shape=(24, 6, 24, 24, 2), seed=0) -> np.ndarray:
    """A mask like a trained DaReNeRF-S highpass mask: whole components and orientations pruned, the rest kept
    in blobs (a scene occupies part of each plane)."""
    rng = np.random.default_rng(seed)
    m = np.zeros(shape, bool)
    yy, xx = np.mgrid[: shape[2], : shape[3]]
    blob = (yy - 10) ** 2 + (xx - 13) ** 2 < 49
    for c in range(shape[0]):
        if rng.random() < 0.4:
            continue  # component unused
        for o in range(shape[1]):
            if rng.random() < 0.5:
                m[c, o] = blob[..., None] & (rng.random(shape[2:]) < 0.8)
    return m


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 1000, 1003])
def test_pack_bits_round_trip_any_length(n):
    m = np.random.default_rng(n).random(n) < 0.3
    packed = codec.pack_bits(m)
    assert len(packed) == (n + 7) // 8
    np.testing.assert_array_equal(codec.unpack_bits(packed, n), m)


def test_pack_bits_order_is_msb_first():
    assert codec.pack_bits(np.array([1, 0, 0, 0, 0, 0, 0, 1, 1], bool)) == bytes([0b10000001, 0b10000000])


def test_unpack_bits_rejects_wrong_length_and_dirty_padding():
    with pytest.raises(codec.CodecError, match="need 2 bytes"):
        codec.unpack_bits(b"\x00", 9)
    with pytest.raises(codec.CodecError, match="padding"):
        codec.unpack_bits(bytes([0xFF, 0xFF]), 9)


# ----------------------------------------------------------------------------------------------- entropy coding
@pytest.mark.parametrize("codec_name", codec.CODECS)
@pytest.mark.parametrize("kind", ["random", "structured", "all_kept", "none_kept"])
def test_masks_round_trip_through_every_codec(codec_name, kind):
    rng = np.random.default_rng(3)
    m = {"random": rng.random((24, 6, 24, 24, 2)) < 0.5, "structured": _structured_mask(),
         "all_kept": np.ones((24, 6, 24, 24, 2), bool), "none_kept": np.zeros((24, 6, 24, 24, 2), bool)}[kind]
    packed = codec.pack_bits(m)
    stored = codec.compress(packed, codec_name)
    back = codec.unpack_bits(codec.decompress(stored, codec_name, len(packed)), m.size).reshape(m.shape)
    np.testing.assert_array_equal(back, m)


def test_lzma_codes_structured_masks_well_and_random_ones_near_their_entropy():
    packed = codec.pack_bits(_structured_mask())
    assert len(codec.compress(packed, "lzma")) < 0.25 * len(packed)
    assert len(codec.compress(packed, "lzma")) < len(codec.compress(packed, "zlib"))
    # i.i.d. bits with p = 0.1 carry H(0.1) = 0.469 bits each: no coder can do better, lzma gets close
    m = np.random.default_rng(0).random(200_000) < 0.1
    n = len(codec.compress(codec.pack_bits(m), "lzma"))
    assert 0.469 * m.size / 8 < n < 0.62 * m.size / 8


def test_decompress_rejects_corrupt_truncated_and_overlong_data():
    data = bytes(range(256)) * 40
    for name in ("zlib", "lzma"):
        stored = codec.compress(data, name)
        with pytest.raises(codec.CodecError):
            codec.decompress(stored[: len(stored) // 2], name, len(data))
        with pytest.raises(codec.CodecError, match="expected"):
            codec.decompress(stored, name, len(data) - 1)  # the decoder stops at length + 1 bytes
        with pytest.raises(codec.CodecError):
            codec.decompress(stored + b"junk", name, len(data))
    with pytest.raises(codec.CodecError, match="unknown codec"):
        codec.decompress(b"", "brotli", 0)
    with pytest.raises(codec.CodecError):
        codec.decompress(b"\xfd7zXZ\x00garbage", "lzma", 10)
