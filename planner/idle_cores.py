"""Torch threads for a model's raster build: as many as the cores other processes leave idle."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

# How often the thread count is re-decided during a build. /proc/stat counts in 10 ms ticks, so
# a shorter window is mostly rounding; a 1M-point raster takes 3-10 s.
WINDOW_S = 0.25
# A core counts as idle when the other processes leave at least this much of it: a second
# thread on a core that is 30% taken makes both threads wait for it at every layer's barrier.
IDLE_ENOUGH = 0.8


def cpu_limit() -> int:
    """The cores this process may use: its CPU affinity, capped by a cgroup v2 quota."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


def _busy_ticks() -> tuple[int, int] | None:
    """(busy, total) clock ticks of all CPUs since boot, from /proc/stat; None off Linux."""
    try:
        with open("/proc/stat", "rb") as fh:
            fields = [int(v) for v in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    if len(fields) < 5:
        return None
    idle = fields[3] + fields[4]  # idle + iowait
    total = sum(fields)  # user nice system idle iowait irq softirq steal (guest is in user)
    return total - idle, total


class IdleThreads:
    """Call before each block of a build: every WINDOW_S it sets torch's thread count to the
    cores the *other* processes left idle over the last window (this process's own CPU time is
    subtracted), between 1 and `max_threads`. On an idle 2-core machine a 1M-point raster then
    takes 3.1 s instead of 6.0 (the same 6 CPU-s); beside a busy one it stays on one thread,
    where a second one only spins at the barriers. Off Linux (no /proc/stat) it keeps one."""

    def __init__(self, max_threads: int | None = None) -> None:
        import torch

        self._torch = torch
        self.max_threads = max(1, max_threads or cpu_limit())
        self.ncpu = max(1, os.cpu_count() or 1)
        self.hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self.threads = 1
        self.used: list[int] = []  # the thread count of every window, for the log and tests
        torch.set_num_threads(1)
        self._mark()

    def _mark(self) -> None:
        self._t = time.monotonic()
        self._own = time.process_time()
        self._ticks = _busy_ticks()

    def free_cores(self) -> float | None:
        """Cores the other processes left idle since the last mark (None: cannot tell)."""
        now = _busy_ticks()
        if now is None or self._ticks is None:
            return None
        busy, total = now[0] - self._ticks[0], now[1] - self._ticks[1]
        if total <= 0:
            return None
        per_cpu = total / self.ncpu  # ticks one CPU had in the window
        own = (time.process_time() - self._own) * self.hz
        others = max(0.0, busy - own) / per_cpu
        return self.ncpu - others

    def __call__(self) -> None:
        if time.monotonic() - self._t < WINDOW_S:
            return
        free = self.free_cores()
        want = 1 if free is None else int(min(self.max_threads, max(1, free + 1 - IDLE_ENOUGH)))
        if want != self.threads:
            self._torch.set_num_threads(want)
            self.threads = want
        self.used.append(want)
        self._mark()
