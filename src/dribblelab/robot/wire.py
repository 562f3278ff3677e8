"""Messages between the runtime and a simulated robot over a loopback socket.

A message is a 4-byte length, a JSON header (its kind, small metadata, and the
name, dtype and shape of each array) and the arrays' raw bytes. Nothing is
unpickled: a message can carry numbers and text only, never code.
"""

from __future__ import annotations

import json
import math
import socket
import struct
from typing import Any

import numpy as np

DTYPES = {"float32", "float64", "int64", "bool"}
MAX_HEADER_BYTES = 1 << 20
MAX_ARRAY_BYTES = 64 << 20


class WireError(ConnectionError):
  """The other side closed the connection or sent something malformed."""


def _recv_exactly(sock: socket.socket, size: int) -> bytes:
  chunks, got = [], 0
  while got < size:
    chunk = sock.recv(min(size - got, 1 << 20))
    if not chunk:
      raise WireError("the other side closed the connection")
    chunks.append(chunk)
    got += len(chunk)
  return b"".join(chunks)


def send(
  sock: socket.socket,
  kind: str,
  meta: dict[str, Any] | None = None,
  arrays: dict[str, np.ndarray] | None = None,
) -> None:
  arrays = {k: np.ascontiguousarray(v) for k, v in (arrays or {}).items()}
  header = {
    "kind": kind,
    "meta": meta or {},
    "arrays": [
      {"name": k, "dtype": str(v.dtype), "shape": list(v.shape)}
      for k, v in arrays.items()
    ],
  }
  for spec in header["arrays"]:
    if spec["dtype"] not in DTYPES:
      raise ValueError(
        f"array '{spec['name']}' of dtype {spec['dtype']} cannot be sent"
      )
  raw = json.dumps(header).encode()
  sock.sendall(
    struct.pack("!I", len(raw)) + raw + b"".join(v.tobytes() for v in arrays.values())
  )


def receive(sock: socket.socket) -> tuple[str, dict[str, Any], dict[str, np.ndarray]]:
  (size,) = struct.unpack("!I", _recv_exactly(sock, 4))
  if size > MAX_HEADER_BYTES:
    raise WireError(f"a message header of {size} bytes is too large")
  try:
    header = json.loads(_recv_exactly(sock, size))
    kind, meta, specs = header["kind"], header["meta"], header["arrays"]
  except (ValueError, KeyError, TypeError) as exc:
    raise WireError(f"a malformed message header ({exc})") from exc
  if not isinstance(kind, str) or not isinstance(meta, dict):
    raise WireError("a malformed message header (kind, meta)")
  if not isinstance(specs, list):
    raise WireError("a malformed message header (arrays)")
  arrays = {}
  for spec in specs:
    name, shape = _checked_spec(spec)
    dtype = np.dtype(spec["dtype"])
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
      raise WireError(f"array '{name}' of {nbytes} bytes is too large")
    data = _recv_exactly(sock, nbytes)
    arrays[name] = np.frombuffer(data, dtype=dtype).reshape(shape).copy()
  return kind, meta, arrays


def _checked_spec(spec: Any) -> tuple[str, tuple[int, ...]]:
  """An array's (name, shape) from its header entry, or WireError."""
  if not isinstance(spec, dict):
    raise WireError("an array spec that is not an object")
  name, dtype, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
  if not isinstance(name, str) or dtype not in DTYPES:
    raise WireError(f"array spec {spec!r}: needs a name and one of {sorted(DTYPES)}")
  if not isinstance(shape, list) or not all(
    isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
  ):
    raise WireError(f"array '{name}': shape {shape!r} is not a list of sizes")
  return name, tuple(shape)
