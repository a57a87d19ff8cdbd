"""The wire format of ``multicup serve`` and :mod:`multicup.service.client`: msgpack maps, arrays as raw bytes.

One request and one reply per ZeroMQ message (REQ/REP). The message's first frame is a msgpack map with
string keys. An array travels either inside it, as ``{"data": bytes, "dtype": str, "shape": [int, ...]}``
(C order, the dtype a numpy name such as ``"float32"`` or ``"<u2"``), or in a frame of its own after the
map, as ``{"frame": k, "dtype": str, "shape": [...]}`` with ``k >= 1`` the frame's index: its raw bytes
are never copied into or out of msgpack (:class:`Frames`; :class:`multicup.service.client.Client` sends arrays of
``FRAME_MIN_BYTES`` or more that way). Every extra frame must be named by exactly one array. Every reply
is a single frame: either a result map or ``{"error": {"type": str, "message": str}}``. The verbs and their
fields are in ``docs/integration.md``.

Decoding never trusts the sender: :func:`unpack` and :func:`decode_array` raise :class:`WireError` (one
line, naming the field) for bytes that are not msgpack, a message that is not a map, an unknown dtype, a
shape whose size does not match the bytes, an array larger than ``MAX_ARRAY_ELEMENTS``, or a frame that
is missing, named twice or not named at all.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from multicup.errors import MulticupError

#: Largest array accepted (elements): a 8192x6144 frame.
MAX_ARRAY_ELEMENTS = 8192 * 6144
#: Most frames a message may have after its map (a plan request has at most six array fields).
MAX_FRAMES = 8
#: Arrays of at least this many bytes travel in a frame of their own (when the sender keeps a frame list).
FRAME_MIN_BYTES = 64 * 1024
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


def encode_array(a: np.ndarray, frames: list | None = None) -> dict:
    """(array) -> ``{"data", "dtype", "shape"}`` (C order); with a ``frames`` list, an array of
    ``FRAME_MIN_BYTES`` or more is appended to it as a byte view and becomes ``{"frame", "dtype", "shape"}``
    (``frame``: its index in the message, the map being frame 0). Either way the array's bytes are viewed,
    not copied: it must not change before the message is sent."""
    a = np.ascontiguousarray(a)
    if a.dtype.name not in DTYPES:
        raise WireError(f"cannot send an array of dtype {a.dtype.name}: use one of {', '.join(DTYPES)}")
    # a byte view, not a copy: msgpack packs any buffer as bin, ZeroMQ sends it as a frame
    data = memoryview(a.reshape(-1)).cast("B") if a.size else b""
    head = {"dtype": a.dtype.str if a.dtype.name != "bool" else "bool", "shape": list(a.shape)}
    if frames is not None and a.nbytes >= FRAME_MIN_BYTES:
        frames.append(data)
        return {"frame": len(frames)} | head
    return {"data": data} | head


class Frames:
    """The frames of one message after its map (frame 1, 2, ...), as buffers; :meth:`take` hands each out
    once, :meth:`check_all_taken` refuses any left over (a sender's bug must not pass unnoticed)."""

    def __init__(self, buffers=()) -> None:
        self.buffers = list(buffers)
        self._taken: set[int] = set()

    def __len__(self) -> int:
        return len(self.buffers)

    def take(self, k: Any, name: str):
        """Frame ``k`` (1-based: the map is frame 0) for the array ``name``; :class:`WireError` when there is
        no such frame or another array took it."""
        if isinstance(k, bool) or not isinstance(k, int):
            raise WireError(f"{name}.frame must be an integer frame index, got {k!r}")
        if not 1 <= k <= len(self.buffers):
            raise WireError(f"{name}.frame is {k}, the message has {len(self.buffers)} frame(s) after its map")
        if k in self._taken:
            raise WireError(f"{name}.frame {k} is already another array's")
        self._taken.add(k)
        return self.buffers[k - 1]

    def check_all_taken(self) -> None:
        """:class:`WireError` naming the frames no array took."""
        left = sorted(set(range(1, len(self.buffers) + 1)) - self._taken)
        if left:
            shown = ", ".join(map(str, left[:5])) + (f" and {len(left) - 5} more" if len(left) > 5 else "")
            raise WireError(f"frame(s) {shown} after the map belong to no array")


def decode_array(obj: Any, name: str, ndim: int | None = None, frames: Frames | None = None) -> np.ndarray:
    """``{"data", "dtype", "shape"}`` (or ``{"frame", "dtype", "shape"}`` with the message's ``frames``) -> a
    read-only numpy array on those bytes; :class:`WireError` naming ``name`` otherwise."""
    if not isinstance(obj, dict) or not {"dtype", "shape"} <= set(obj) or ("data" in obj) == ("frame" in obj):
        raise WireError(f"{name} must be a map with data (bytes) or frame (an index), dtype and shape")
    if "frame" in obj:
        data = (frames if frames is not None else Frames()).take(obj["frame"], name)
    else:
        data = obj["data"]
    dtype, shape = obj["dtype"], obj["shape"]
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"{name}.data must be bytes, got {type(data).__name__}")
    data = memoryview(data).cast("B") if isinstance(data, memoryview) and data.format != "B" else data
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
    if isinstance(data, memoryview):
        data = data.toreadonly()  # (a ZeroMQ frame's buffer is writable)
    a = np.frombuffer(data, dtype=dt).reshape(shape)  # read-only, on the message's bytes (no copy)
    if not a.flags.aligned:  # (a frame may start at any address)
        a = a.copy()
        a.flags.writeable = False
    return a


def error_reply(kind: str, message: str) -> dict:
    """``{"error": {"type": kind, "message": message}}``."""
    return {"error": {"type": str(kind), "message": str(message)}}
