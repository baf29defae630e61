"""A raster build's torch threads follow the cores the other processes leave idle."""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
import torch

from uavfl.planner import idle_cores
from uavfl.planner.idle_cores import IdleThreads, cpu_limit
from uavfl.planner.outage_map import build_map


class FakeClock:
    """/proc/stat and this process's CPU time, advanced by hand (2 CPUs, 100 ticks a second)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.busy = 0
        self.total = 0
        self.own_s = 0.0
        self.t = 0.0
        monkeypatch.setattr(idle_cores, "_busy_ticks", lambda: (self.busy, self.total))
        monkeypatch.setattr(idle_cores.time, "process_time", lambda: self.own_s)
        monkeypatch.setattr(idle_cores.time, "monotonic", lambda: self.t)
        monkeypatch.setattr(idle_cores.os, "cpu_count", lambda: 2)

    def window(self, own_cores: float, other_cores: float, seconds: float = 0.5) -> None:
        """`seconds` pass with this process using own_cores and the others other_cores."""
        self.t += seconds
        self.total += round(2 * 100 * seconds)
        self.busy += round((own_cores + other_cores) * 100 * seconds)
        self.own_s += own_cores * seconds


@pytest.fixture
def threads() -> Any:
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_threads_follow_the_idle_cores_of_the_other_processes(
    monkeypatch: pytest.MonkeyPatch, threads: None
) -> None:
    clock = FakeClock(monkeypatch)
    pace = IdleThreads(max_threads=2)
    assert pace.threads == 1 and torch.get_num_threads() == 1
    pace()  # less than a window: nothing decided
    assert pace.used == []
    clock.window(own_cores=1.0, other_cores=0.05)  # the other core is idle
    pace()
    assert pace.threads == 2 and torch.get_num_threads() == 2
    clock.window(own_cores=2.0, other_cores=0.0)  # its own two threads do not count against it
    pace()
    assert pace.threads == 2
    clock.window(own_cores=1.5, other_cores=0.5)  # another process takes half a core
    pace()
    assert pace.threads == 1 and torch.get_num_threads() == 1
    clock.window(own_cores=1.0, other_cores=1.0)
    pace()
    assert pace.used == [2, 2, 1, 1]


def test_never_more_threads_than_allowed_nor_fewer_than_one(
    monkeypatch: pytest.MonkeyPatch, threads: None
) -> None:
    clock = FakeClock(monkeypatch)
    pace = IdleThreads(max_threads=1)
    clock.window(own_cores=1.0, other_cores=0.0)
    pace()
    assert pace.threads == 1
    pace2 = IdleThreads(max_threads=8)
    clock.window(own_cores=0.0, other_cores=2.0)  # the machine is full
    pace2()
    assert pace2.threads == 1


def test_without_proc_stat_it_keeps_one_thread(
    monkeypatch: pytest.MonkeyPatch, threads: None
) -> None:
    monkeypatch.setattr(idle_cores, "_busy_ticks", lambda: None)
    monkeypatch.setattr(idle_cores, "WINDOW_S", 0.0)
    pace = IdleThreads(max_threads=4)
    pace()
    assert pace.used == [1] and torch.get_num_threads() == 1


def test_the_real_proc_stat_reads() -> None:
    ticks = idle_cores._busy_ticks()
    if sys.platform != "linux":
        assert ticks is None
        return
    assert ticks is not None and 0 <= ticks[0] <= ticks[1]
    assert 1 <= cpu_limit() <= (idle_cores.os.cpu_count() or 1)


def test_beside_processes_that_fill_every_core_a_build_stays_on_one_thread(
    threads: None,
) -> None:
    """Real processes, real /proc/stat: one spinning process per core, then a raster build."""
    n = idle_cores.os.cpu_count() or 1
    spin = [
        subprocess.Popen(
            [sys.executable, "-c", "import time\nt=time.time()\nwhile time.time()-t<60: pass"]
        )
        for _ in range(n)
    ]
    try:
        time.sleep(0.3)
        pace = IdleThreads()
        calls = []

        def fn(xy: np.ndarray) -> np.ndarray:
            time.sleep(0.01)  # ~1 s over 100 blocks: several windows
            calls.append(torch.get_num_threads())
            return np.zeros(len(xy))

        omap = build_map(fn, 1000.0, 1000.0, 1000.0 / 639, pace)  # 640 x 640 corners
        assert omap.values.shape == (639, 639)
        assert len(pace.used) >= 2
        assert set(pace.used) == {1} and set(calls) == {1}
    finally:
        for p in spin:
            p.kill()
            p.wait(timeout=10)


@pytest.mark.parametrize("raster_threads", [0, 2])
def test_a_build_puts_the_services_thread_count_back(raster_threads: int, threads: None) -> None:
    from types import SimpleNamespace

    from uavfl.planner.model_store import _build

    torch.set_num_threads(1)
    seen = []

    def fn(xy: np.ndarray) -> np.ndarray:
        seen.append(torch.get_num_threads())
        return np.full(len(xy), 0.5)

    meta = SimpleNamespace(spec=SimpleNamespace(width_m=1000.0, length_m=500.0))
    omap = _build(fn, meta, 100.0, raster_threads)
    assert omap.values.shape == (5, 10) and np.all(omap.values == 0.5)
    assert torch.get_num_threads() == 1
    if raster_threads:
        assert set(seen) == {raster_threads}


def test_the_raster_threads_setting_is_validated() -> None:
    from pydantic import ValidationError

    from uavfl.planner.settings import Settings

    assert Settings().raster_threads == 0
    with pytest.raises(ValidationError):
        Settings(raster_threads=-1)
