"""A UAV's own measurement log D_u = {(x, y, l)}: append-only on its own storage.

In the RSRP mode (common/rsrp.py) a row also carries the modem's report (K cell ids and their
RSRP steps) and the outage that report implies; a link-mode log is byte for byte the paper's.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.errors import DataLogError
from uavfl.common.files import atomic_write_bytes
from uavfl.common.rsrp import TAIL_FRACTIONS

_ROW = np.dtype([("x", "<f4"), ("y", "<f4"), ("label", "<f4")])
TAILS = len(TAIL_FRACTIONS)


def row_dtype(report_cells: int = 0) -> np.dtype:
    """A row's layout: x, y, label, and with a K-cell RSRP report its outage, cells and steps."""
    if report_cells <= 0:
        return _ROW
    k = int(report_cells)
    return np.dtype(
        [
            ("x", "<f4"),
            ("y", "<f4"),
            ("label", "<f4"),
            # the report's outage at each tail fraction of common/rsrp.py TAIL_FRACTIONS
            ("report_outage", "<f4", (TAILS,)),
            # held-out rows: the same of the other half of the place's reports (its mean is the
            # target, half the difference a draw of its noise: client/holdout.py); training: NaN
            ("twin_outage", "<f4", (TAILS,)),
            ("cells", "<i2", (k,)),
            ("rsrp", "<i2", (k,)),
        ]
    )


class DataLog:
    """Rows in `measurements.bin` plus `state.json` (identity, flight state, committed count).

    Appends write the rows first and commit the new count in state.json second (atomically), so a
    crash between the two loses nothing committed: rows beyond the committed count are cut off
    when the log is opened again.

    In memory the rows live in two growable buffers (positions float32 (n, 2), labels int64)
    that double when full, so an append costs O(new rows) and `xy` / `labels` are views, never
    copies: a round's cost does not grow with the size of the log.
    """

    def __init__(self, folder: str | Path, identity: dict[str, Any], report_cells: int = 0) -> None:
        self.folder = Path(folder)
        self.dtype = row_dtype(report_cells)
        self._rsrp = report_cells > 0
        self._report_outage = np.empty((0, TAILS), dtype=np.float32)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rows_path = self.folder / "measurements.bin"
        self.state_path = self.folder / "state.json"
        self.identity = identity
        self.state: dict[str, Any] = {}
        self._n = 0
        self._xy = np.empty((0, 2), dtype=np.float32)
        self._labels = np.empty(0, dtype=np.int64)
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
        size = self.rows_path.stat().st_size if self.rows_path.is_file() else 0
        row = self.dtype.itemsize
        if size < count * row:
            raise DataLogError(f"{self.rows_path}: {size // row} rows, {count} committed")
        if size > count * row:  # an append that never committed
            with open(self.rows_path, "r+b") as fh:
                fh.truncate(count * row)
        raw = np.fromfile(self.rows_path, dtype=self.dtype, count=count) if count else None
        self.state = state
        if raw is not None:
            self._put(raw)

    def _put(self, rows: np.ndarray) -> None:
        """Copy rows into the buffers, doubling them when full (amortised O(len(rows)))."""
        need = self._n + len(rows)
        if need > len(self._labels):
            cap = max(1024, need, 2 * len(self._labels))
            xy = np.empty((cap, 2), dtype=np.float32)
            labels = np.empty(cap, dtype=np.int64)
            xy[: self._n] = self._xy[: self._n]
            labels[: self._n] = self._labels[: self._n]
            self._xy, self._labels = xy, labels
            if self._rsrp:
                ro = np.empty((cap, TAILS), dtype=np.float32)
                ro[: self._n] = self._report_outage[: self._n]
                self._report_outage = ro
        self._xy[self._n : need, 0] = rows["x"]
        self._xy[self._n : need, 1] = rows["y"]
        self._labels[self._n : need] = rows["label"]
        if self._rsrp:
            self._report_outage[self._n : need] = rows["report_outage"]
        self._n = need

    def __len__(self) -> int:
        return self._n

    @property
    def xy(self) -> np.ndarray:
        """Positions, float32 (n, 2): a view of the buffer (do not write to it)."""
        return self._xy[: self._n]

    @property
    def labels(self) -> np.ndarray:
        """Labels, int64 (n,): a view of the buffer (do not write to it)."""
        return self._labels[: self._n]

    @property
    def report_outage(self) -> np.ndarray:
        """The outage each row's RSRP report implies at each tail fraction, float32 (n, TAILS):
        a view (RSRP logs only)."""
        if not self._rsrp:
            raise DataLogError(f"{self.folder}: a link-mode log has no RSRP reports")
        return self._report_outage[: self._n]

    def append(
        self,
        xy: np.ndarray,
        labels: np.ndarray,
        extra_state: dict[str, Any],
        report: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Append measurements and commit them together with the flight's new state.

        An RSRP log's rows need `report`: {"report_outage" (n, TAILS), "cells" (n, K), "rsrp"
        (n, K)} and, for held-out rows, "twin_outage" (n, TAILS).
        """
        if len(labels):
            rows = np.empty(len(labels), dtype=self.dtype)
            rows["x"], rows["y"], rows["label"] = xy[:, 0], xy[:, 1], labels
            if self._rsrp:
                if report is None:
                    raise DataLogError(f"{self.folder}: an RSRP log's rows need their reports")
                for k in ("report_outage", "cells", "rsrp"):
                    rows[k] = report[k]
                rows["twin_outage"] = report.get("twin_outage", np.nan)
            with open(self.rows_path, "ab") as fh:
                fh.write(rows.tobytes())
                fh.flush()
                os.fsync(fh.fileno())
            self._put(rows)
        self.state = {**self.state, **extra_state, "count": self._n}
        atomic_write_bytes(self.state_path, json.dumps(self.state).encode())


def logged_cells(state: dict[str, Any]) -> int:
    """K of the RSRP reports a log's rows carry, from its state's identity (0: a link log)."""
    ident = state.get("identity")
    modem = ident.get("modem") if isinstance(ident, dict) else None
    if not isinstance(modem, dict):
        return 0
    try:
        return int(modem["cells"])
    except (KeyError, TypeError, ValueError) as err:
        raise DataLogError(f"a log's modem identity is unreadable ({err})") from None


def read_committed_rows(folder: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """(the committed rows as structured records of the log's own row_dtype, state), read only.

    Unlike opening a DataLog, this never truncates an uncommitted tail: another process may be
    appending to the log right now (the simulation runtime can run one UAV's evaluate and its
    next round's training at once). A folder without a log reads as empty, with state {}.
    """
    path = Path(folder)
    try:
        state = json.loads((path / "state.json").read_text())
    except FileNotFoundError:
        return np.empty(0, dtype=_ROW), {}
    except (OSError, json.JSONDecodeError) as err:
        raise DataLogError(f"{path / 'state.json'}: unreadable ({err})") from err
    count = int(state.get("count", 0))
    dt = row_dtype(logged_cells(state))
    raw = np.fromfile(path / "measurements.bin", dtype=dt, count=count) if count else None
    if raw is None:
        return np.empty(0, dtype=dt), state
    if len(raw) < count:
        raise DataLogError(f"{path / 'measurements.bin'}: {len(raw)} rows, {count} committed")
    return raw, state


def read_committed(folder: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(positions (n, 2) float32, labels (n,) int64, state) of a log's committed rows, read
    only (`read_committed_rows`)."""
    raw, state = read_committed_rows(folder)
    xy = np.column_stack([raw["x"], raw["y"]]).astype(np.float32).reshape(-1, 2)
    return xy, raw["label"].astype(np.int64), state
