"""Local wire format between the thin ClientApp and its UAV worker: JSON header + raw arrays.

Only stdlib and numpy are imported here: the ClientApp may run in a process of its own (Flower's
SuperExec starts one per message with `--executor flower`; the warm executor keeps one), and
importing torch there would cost ~3 CPU-seconds per UAV per round. No pickle: the
header is JSON, the arrays are raw little-endian float32 bytes, and the socket is authenticated
with a per-UAV key (multiprocessing.connection's HMAC challenge).
"""

from __future__ import annotations

import json
import os
import secrets
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client, Connection
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.errors import WireError

MAX_FRAME = 64 * 1024 * 1024
SOCKET_NAME = "uav.sock"
KEY_NAME = "uav.key"


def send(conn: Connection, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    names = sorted(arrays)
    meta = [{"name": k, "shape": list(arrays[k].shape)} for k in names]
    conn.send_bytes(json.dumps({**header, "arrays": meta}).encode())
    for k in names:
        conn.send_bytes(np.ascontiguousarray(arrays[k], dtype="<f4").tobytes())


def recv(conn: Connection) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    header = json.loads(conn.recv_bytes(MAX_FRAME))
    arrays: dict[str, np.ndarray] = {}
    for item in header.pop("arrays", []):
        buf = conn.recv_bytes(MAX_FRAME)
        shape = tuple(int(s) for s in item["shape"])
        arr = np.frombuffer(buf, dtype="<f4")
        if arr.size != int(np.prod(shape)):
            raise WireError(f"array {item['name']}: {arr.size} values for shape {shape}")
        arrays[str(item["name"])] = arr.reshape(shape)
    return header, arrays


def make_key(data_dir: Path) -> bytes:
    """A fresh secret for this worker, readable by its owner only."""
    key = secrets.token_bytes(32)
    path = data_dir / KEY_NAME
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(key)
    return key


def call(
    data_dir: str | Path, header: dict[str, Any], arrays: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One request/response with the UAV worker that owns data_dir."""
    folder = Path(data_dir)
    try:
        key = (folder / KEY_NAME).read_bytes()
        with Client(str(folder / SOCKET_NAME), family="AF_UNIX", authkey=key) as conn:
            send(conn, header, arrays)
            reply, out = recv(conn)
    except (OSError, EOFError, ValueError, AuthenticationError) as err:
        raise WireError(f"UAV worker at {folder} is not reachable: {err}") from err
    if not reply.get("ok"):
        raise WireError(f"UAV worker at {folder} failed: {reply.get('error')}")
    return reply, out
