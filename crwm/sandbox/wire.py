"""The sandbox wire format: a JSON header plus raw numeric buffers, read and written under a deadline.

Frame = 8-byte little-endian header length, the UTF-8 JSON header, then the buffers back to back.
The header's `arrays` list gives each buffer's name, dtype (from a fixed numeric allow-list, so a
frame can never carry objects) and shape. Nothing is ever pickled.
"""

from __future__ import annotations

import json
import os
import select
import struct
import time
from typing import Any

import numpy as np

DTYPES = {
    "float64": np.float64,
    "float32": np.float32,
    "int64": np.int64,
    "int32": np.int32,
    "bool": np.bool_,
    "uint8": np.uint8,
}
MAX_HEADER_BYTES = 16 << 20
OBS_PREFIX = "obs:"  # observation arrays travel as `obs:<name>`


class WireError(Exception):
    """The other end died, timed out or sent a malformed frame."""


def encode(meta: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """One frame holding `meta` (JSON-able) and numeric `arrays`."""
    specs, chunks = [], []
    for name, a in (arrays or {}).items():
        a = np.ascontiguousarray(a)
        dtype = a.dtype.name if a.dtype.name in DTYPES else None
        if dtype is None:
            a = np.ascontiguousarray(a, dtype=np.float64)
            dtype = "float64"
        specs.append({"name": name, "dtype": dtype, "shape": list(a.shape)})
        chunks.append(a.tobytes())
    header = json.dumps({"meta": meta, "arrays": specs}, allow_nan=True).encode()
    return struct.pack("<Q", len(header)) + header + b"".join(chunks)


def decode(header: bytes, body: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    try:
        parsed = json.loads(header)
        specs = parsed["arrays"]
        meta = parsed["meta"]
    except (ValueError, KeyError, TypeError) as e:
        raise WireError(f"malformed frame header ({e})") from None
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for spec in specs:
        dtype = DTYPES.get(spec.get("dtype"))
        shape = spec.get("shape")
        if dtype is None or not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
            raise WireError(f"malformed array spec {spec!r}")
        n = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        if offset + n > len(body):
            raise WireError("frame body shorter than its header says")
        arrays[spec["name"]] = (
            np.frombuffer(body, dtype=dtype, count=n // np.dtype(dtype).itemsize, offset=offset).reshape(shape).copy()
        )
        offset += n
    return meta, arrays


def body_size(header: bytes) -> int:
    try:
        specs = json.loads(header)["arrays"]
        return sum(int(np.prod(s["shape"], dtype=np.int64)) * np.dtype(DTYPES[s["dtype"]]).itemsize for s in specs)
    except (ValueError, KeyError, TypeError) as e:
        raise WireError(f"malformed frame header ({e})") from None


def read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    """Read exactly n bytes from fd before `deadline` (time.monotonic), or raise WireError."""
    chunks: list[bytes] = []
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WireError("timed out")
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise WireError("timed out")
        chunk = os.read(fd, min(n - got, 1 << 20))
        if not chunk:
            raise WireError("the other end closed the pipe")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _read_header(fd: int, deadline: float | None, max_bytes: int) -> tuple[bytes, bytes, int]:
    """(length prefix, header, body size) of the next frame; oversized frames are refused before the body."""
    prefix = read_exact(fd, 8, deadline)
    (n,) = struct.unpack("<Q", prefix)
    if n > min(MAX_HEADER_BYTES, max_bytes):
        raise WireError(f"frame header of {n} bytes exceeds the limit")
    header = read_exact(fd, n, deadline)
    size = body_size(header)
    if n + size > max_bytes:
        raise WireError(f"frame of {n + size} bytes exceeds the limit of {max_bytes} bytes")
    return prefix, header, size


def read_frame(
    fd: int, deadline: float | None, max_bytes: int = 1 << 30
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read one frame; frames over `max_bytes` are refused before their body is read."""
    _, header, size = _read_header(fd, deadline, max_bytes)
    return decode(header, read_exact(fd, size, deadline))


def read_raw(fd: int, deadline: float | None, max_bytes: int = 1 << 30) -> tuple[dict[str, Any], bytes]:
    """Read one frame without decoding its arrays: (meta, the whole frame's bytes), to pass it on."""
    prefix, header, size = _read_header(fd, deadline, max_bytes)
    try:
        meta = json.loads(header)["meta"]
    except (ValueError, KeyError, TypeError) as e:
        raise WireError(f"malformed frame header ({e})") from None
    return meta, prefix + header + read_exact(fd, size, deadline)


def split_frame(frame: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Decode a whole frame held in memory."""
    (n,) = struct.unpack("<Q", frame[:8])
    return decode(frame[8 : 8 + n], frame[8 + n :])


def write_all(fd: int, data: bytes, deadline: float | None) -> None:
    """Write all of `data` to fd before `deadline`, or raise WireError.

    Give a non-blocking fd when the reader may stall: a blocking write of a large chunk waits
    for the whole chunk and can overrun the deadline.
    """
    view = memoryview(data)
    while view:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WireError("timed out")
            _, ready, _ = select.select([], [fd], [], left)
            if not ready:
                raise WireError("timed out")
        try:
            n = os.write(fd, view[: 1 << 20])
        except BlockingIOError:
            continue
        except BrokenPipeError:
            raise WireError("the other end closed the pipe") from None
        view = view[n:]
