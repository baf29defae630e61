"""Model weights as one flat float32 vector plus a layout string, for Flower messages.

Flower 1.42 moves every Array of a message as separate objects (the Array and its chunk), each
one an HTTP request on every hop (ServerApp -> SuperLink -> SuperNode -> ClientApp and back).
Sending the 8 tensors of the MLP as one vector cuts a round message from ~20 objects to ~6;
FedAvg's weighted mean is element-wise, so it is the same on the flat vector. Numpy only: the
thin ClientApp imports this.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np

from uavfl.common.errors import PackingError

FLAT_KEY = "flat"  # the ArrayRecord key of the packed weights
LAYOUT_KEY = "weight-layout"  # the ConfigRecord key of the layout string


def pack(weights: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str]:
    """(flat float32 vector, layout) of named tensors, in their given order."""
    layout = json.dumps([[k, list(np.shape(v))] for k, v in weights.items()])
    parts = [np.asarray(v, dtype=np.float32).ravel() for v in weights.values()]
    flat = np.concatenate(parts) if parts else np.zeros(0, np.float32)
    return flat, layout


def unpack(flat: np.ndarray, layout: str) -> dict[str, np.ndarray]:
    """Named tensors (views into `flat`, as float32) from a vector made by `pack`."""
    try:
        entries = json.loads(layout)
        names_shapes = [(str(k), tuple(int(d) for d in shape)) for k, shape in entries]
    except (ValueError, TypeError) as err:
        raise PackingError(f"weight layout is not a list of [name, shape]: {err}") from None
    vec = np.asarray(flat, dtype=np.float32).ravel()
    sizes = [int(np.prod(shape)) for _, shape in names_shapes]
    if sum(sizes) != vec.size:
        raise PackingError(f"layout needs {sum(sizes)} values, the vector has {vec.size}")
    if len({k for k, _ in names_shapes}) != len(names_shapes):
        raise PackingError("weight layout repeats a name")
    out: dict[str, np.ndarray] = {}
    lo = 0
    for (name, shape), size in zip(names_shapes, sizes, strict=True):
        out[name] = vec[lo : lo + size].reshape(shape)
        lo += size
    return out
