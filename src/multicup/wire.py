"""The wire format of ``multicup serve`` and :mod:`multicup.client`: msgpack maps, arrays as raw bytes.

One request and one reply per ZeroMQ message (REQ/REP), each a msgpack map with string keys. An array
travels as ``{"data": bytes, "dtype": str, "shape": [int, ...]}`` (C order, the dtype a numpy name such as
``"float32"`` or ``"<u2"``). Every reply is either a result map or ``{"error": {"type": str, "message":
str}}``. The verbs and their fields are in ``docs/integration.md``.

Decoding never trusts the sender: :func:`unpack` and :func:`decode_array` raise :class:`WireError` (one
line, naming the field) for bytes that are not msgpack, a message that is not a map, an unknown dtype, a
shape whose size does not match the bytes, or an array larger than ``MAX_ARRAY_ELEMENTS``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from multicup.errors import MulticupError

#: Largest array accepted (elements): a 8192x6144 frame.
MAX_ARRAY_ELEMENTS = 8192 * 6144
#: Dtypes an array may have on the wire.
DTYPES = ("float32", "float64", "uint8", "uint16", "int16", "int32", "int64", "uint32", "bool")


class WireError(MulticupError):
    """A message that cannot be decoded (its ``type`` on the wire is ``"MalformedMessage"``)."""


def _require_msgpack():
    try:
        import msgpack
    except ImportError:  # pragma: no cover - the serve extra installs it
        raise MulticupError("the planning service needs msgpack and pyzmq: pip install 'multicup[serve]'") from None
    return msgpack


def pack(obj: dict) -> bytes:
    """A map -> msgpack bytes (numpy scalars become Python numbers)."""
    return _require_msgpack().packb(obj, use_bin_type=True, default=_default)


def _default(o: Any):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return encode_array(o)
    raise TypeError(f"cannot send {type(o).__name__}")


def unpack(raw: bytes) -> dict:
    """msgpack bytes -> map; :class:`WireError` for anything else."""
    msgpack = _require_msgpack()
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=True, max_bin_len=8 * MAX_ARRAY_ELEMENTS)
    except Exception as exc:  # msgpack raises several types for bad input (ExtraData, FormatError, ...)
        raise WireError(f"message is not valid msgpack ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(obj, dict):
        raise WireError(f"message must be a msgpack map, got {type(obj).__name__}")
    return obj


def encode_array(a: np.ndarray) -> dict:
    """(array) -> ``{"data", "dtype", "shape"}`` (C order)."""
    a = np.ascontiguousarray(a)
    if a.dtype.name not in DTYPES:
        raise WireError(f"cannot send an array of dtype {a.dtype.name}: use one of {', '.join(DTYPES)}")
    # a byte view, not a copy: msgpack packs any buffer as bin (the array must not change before pack())
    data = memoryview(a.reshape(-1)).cast("B") if a.size else b""
    return {"data": data, "dtype": a.dtype.str if a.dtype.name != "bool" else "bool", "shape": list(a.shape)}


def decode_array(obj: Any, name: str, ndim: int | None = None) -> np.ndarray:
    """``{"data", "dtype", "shape"}`` -> a read-only numpy array on those bytes; :class:`WireError` naming
    ``name`` otherwise."""
    if not isinstance(obj, dict) or not {"data", "dtype", "shape"} <= set(obj):
        raise WireError(f"{name} must be a map with data (bytes), dtype and shape")
    data, dtype, shape = obj["data"], obj["dtype"], obj["shape"]
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"{name}.data must be bytes, got {type(data).__name__}")
    try:
        dt = np.dtype(dtype) if isinstance(dtype, str) else None
    except TypeError:
        dt = None
    if dt is None or dt.name not in DTYPES:
        raise WireError(f"{name}.dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    if (not isinstance(shape, (list, tuple)) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                       for s in shape)):
        raise WireError(f"{name}.shape must be a list of non-negative integers, got {shape!r}")
    if ndim is not None and len(shape) != ndim:
        raise WireError(f"{name} must have {ndim} dimensions, got shape {list(shape)}")
    n = math.prod(shape)
    if n > MAX_ARRAY_ELEMENTS:
        raise WireError(f"{name} has {n} elements, more than {MAX_ARRAY_ELEMENTS}")
    if len(data) != n * dt.itemsize:
        raise WireError(f"{name}: shape {list(shape)} of {dt.name} needs {n * dt.itemsize} bytes, got {len(data)}")
    return np.frombuffer(data, dtype=dt).reshape(shape)  # read-only, on the message's bytes (no copy)


def error_reply(kind: str, message: str) -> dict:
    """``{"error": {"type": kind, "message": message}}``."""
    return {"error": {"type": str(kind), "message": str(message)}}
