"""Compact, pickle-free array storage: float32/int32 ``.npy`` bytes, booleans as packed bits."""

from __future__ import annotations

import io

import numpy as np

NPY = "npy"
BITS = "bits"


def encode(array: np.ndarray) -> tuple[str, list[int], bytes]:
    """``(encoding, shape, data)`` of an array. Floats are stored as float32 (NaN stays NaN),
    integers as int32, booleans as ``np.packbits`` of the flattened array."""
    shape = [int(n) for n in array.shape]
    if array.dtype == np.bool_:
        return BITS, shape, np.packbits(array.reshape(-1)).tobytes()
    if array.dtype.kind == "f":
        stored = array.astype(np.float32)
    elif array.dtype.kind in "iu":
        stored = array.astype(np.int32)
    else:
        raise TypeError(f"cannot store an array of dtype {array.dtype}")
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(stored), allow_pickle=False)
    return NPY, shape, buffer.getvalue()


def decode(encoding: str, shape: list[int], data: bytes) -> np.ndarray:
    """The array that :func:`encode` stored."""
    if encoding == BITS:
        count = int(np.prod(shape)) if shape else 1
        bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=count)
        return bits.astype(bool).reshape(shape)
    if encoding == NPY:
        array: np.ndarray = np.load(io.BytesIO(data), allow_pickle=False)
        return array
    raise ValueError(f"unknown array encoding {encoding!r}")


def encode_all(arrays: dict[str, np.ndarray]) -> dict[str, tuple[str, list[int], bytes]]:
    """Every array of a result, encoded."""
    return {name: encode(np.asarray(value)) for name, value in arrays.items()}
