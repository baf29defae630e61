"""The UAV data log: persistence, crash safety, identity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavfl.client.dataset import DataLog, DataLogError

ID = {"uav_id": 1, "num_uavs": 3, "seed": 0, "scenario_sha256": "x"}


def test_append_and_reopen(tmp_path: Path) -> None:
    log = DataLog(tmp_path, ID)
    log.append(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([1, 0]), {"flight": {"a": 1}})
    log.append(np.array([[5.0, 6.0]]), np.array([1]), {"flight": {"a": 2}})
    again = DataLog(tmp_path, ID)
    assert len(again) == 3
    assert np.array_equal(again.xy, [[1, 2], [3, 4], [5, 6]])
    assert np.array_equal(again.labels, [1, 0, 1])
    assert again.state["flight"] == {"a": 2}


def test_uncommitted_rows_are_cut_off(tmp_path: Path) -> None:
    log = DataLog(tmp_path, ID)
    log.append(np.array([[1.0, 2.0]]), np.array([1]), {})
    with open(log.rows_path, "ab") as fh:  # a crash after writing rows, before the commit
        fh.write(b"\x00" * 24)
    again = DataLog(tmp_path, ID)
    assert len(again) == 1
    assert log.rows_path.stat().st_size == 12


def test_foreign_folder_refused(tmp_path: Path) -> None:
    DataLog(tmp_path, ID).append(np.array([[1.0, 2.0]]), np.array([1]), {})
    with pytest.raises(DataLogError, match="empty --data-dir"):
        DataLog(tmp_path, {**ID, "uav_id": 2})


def test_appends_cost_the_new_rows_not_the_log(tmp_path: Path) -> None:
    """Buffers double when full: 200 appends reallocate a handful of times, never per append,
    and xy / labels are views of the buffers (no copy of the whole log per round)."""
    log = DataLog(tmp_path, ID)
    buffers = set()
    rng = np.random.default_rng(0)
    for _ in range(200):
        log.append(rng.uniform(0, 100, (500, 2)), rng.integers(0, 2, 500), {})
        buffers.add(id(log._xy))
        assert np.shares_memory(log.xy, log._xy) and np.shares_memory(log.labels, log._labels)
    assert len(log) == 100_000
    assert len(buffers) <= 8, len(buffers)  # 1024 -> ... -> 131072 rows
    again = DataLog(tmp_path, ID)
    np.testing.assert_array_equal(again.xy, log.xy)
    np.testing.assert_array_equal(again.labels, log.labels)
    assert again.xy.dtype == np.float32 and again.labels.dtype == np.int64
