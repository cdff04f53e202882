"""Compact array storage: float32/int32 .npy without pickle, booleans as packed bits."""

from __future__ import annotations

import numpy as np
import pytest

from store.arrays import BITS, NPY, decode, encode


def test_floats_round_trip_as_float32_and_keep_nan() -> None:
    values = np.array([[1.25, np.nan], [np.pi, -0.0]])
    encoding, shape, data = encode(values)
    assert encoding == NPY and shape == [2, 2]
    back = decode(encoding, shape, data)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, values.astype(np.float32))
    assert np.isnan(back[0, 1])


def test_booleans_are_packed_bits() -> None:
    rng = np.random.default_rng(0)
    visible = rng.random((101, 7, 5)) < 0.5
    encoding, shape, data = encode(visible)
    assert encoding == BITS
    assert len(data) == (visible.size + 7) // 8
    np.testing.assert_array_equal(decode(encoding, shape, data), visible)


def test_integers_are_int32_and_empty_arrays_work() -> None:
    for values in (np.arange(12).reshape(3, 4), np.zeros((0, 3), dtype=np.int64)):
        back = decode(*encode(values))
        assert back.dtype == np.int32
        np.testing.assert_array_equal(back, values)
    assert decode(*encode(np.zeros((0,), dtype=bool))).shape == (0,)


def test_objects_are_refused_and_pickles_never_loaded() -> None:
    with pytest.raises(TypeError):
        encode(np.array([{"a": 1}], dtype=object))
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="pickle"):
        decode(NPY, [1], buffer.getvalue())
