"""A UAV's own measurement log D_u = {(x, y, l)}: append-only on its own storage."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.errors import DataLogError
from uavfl.common.modelfile import atomic_write_bytes

_ROW = np.dtype([("x", "<f4"), ("y", "<f4"), ("label", "<f4")])


class DataLog:
    """Rows in `measurements.bin` plus `state.json` (identity, flight state, committed count).

    Appends write the rows first and commit the new count in state.json second (atomically), so a
    crash between the two loses nothing committed: rows beyond the committed count are cut off
    when the log is opened again.
    """

    def __init__(self, folder: str | Path, identity: dict[str, Any]) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rows_path = self.folder / "measurements.bin"
        self.state_path = self.folder / "state.json"
        self.identity = identity
        self.state: dict[str, Any] = {}
        self._data = np.empty(0, dtype=_ROW)
        self._load()

    def _load(self) -> None:
        if not self.state_path.is_file():
            self.rows_path.unlink(missing_ok=True)
            self.state = {"identity": self.identity, "count": 0}
            return
        try:
            state = json.loads(self.state_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise DataLogError(
                f"{self.state_path}: unreadable ({err}); use an empty folder"
            ) from err
        if state.get("identity") != self.identity:
            raise DataLogError(
                f"{self.folder} holds the data of {state.get('identity')}, not {self.identity}; "
                "give this UAV an empty --data-dir (or delete the folder to start over)"
            )
        count = int(state["count"])
        raw = np.fromfile(self.rows_path, dtype=_ROW) if self.rows_path.is_file() else self._data
        if raw.shape[0] < count:
            raise DataLogError(f"{self.rows_path}: {raw.shape[0]} rows, {count} committed")
        if raw.shape[0] > count:  # an append that never committed
            with open(self.rows_path, "r+b") as fh:
                fh.truncate(count * _ROW.itemsize)
        self._data = raw[:count].copy()
        self.state = state

    def __len__(self) -> int:
        return int(self._data.shape[0])

    @property
    def xy(self) -> np.ndarray:
        return np.column_stack([self._data["x"], self._data["y"]])

    @property
    def labels(self) -> np.ndarray:
        return self._data["label"].astype(np.int64)

    def append(self, xy: np.ndarray, labels: np.ndarray, extra_state: dict[str, Any]) -> None:
        """Append measurements and commit them together with the flight's new state."""
        rows = np.empty(len(labels), dtype=_ROW)
        rows["x"], rows["y"], rows["label"] = xy[:, 0], xy[:, 1], labels
        with open(self.rows_path, "ab") as fh:
            fh.write(rows.tobytes())
            fh.flush()
            os.fsync(fh.fileno())
        self._data = np.concatenate([self._data, rows])
        self.state = {**self.state, **extra_state, "count": len(self._data)}
        atomic_write_bytes(self.state_path, json.dumps(self.state).encode())
