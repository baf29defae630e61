"""The UAV worker's training runs at a lower priority than Flower's message handling."""

from __future__ import annotations

import os
import threading

from uavfl.client.worker import TRAIN_NICE, lower_priority


def test_lower_priority_applies_to_the_calling_thread_only() -> None:
    seen: dict[str, int] = {}

    def train() -> None:
        before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        lower_priority()
        seen["after"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        seen["before"] = before

    main_before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    t = threading.Thread(target=train)
    t.start()
    t.join(10)
    assert seen["after"] == max(seen["before"], TRAIN_NICE)
    # the process's other threads (here: the test's) keep their priority
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == main_before
