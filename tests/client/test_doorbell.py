"""The task doorbell: a ring wakes a waiting executor, no ring is lost, a stop ends the wait."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator

import pytest

from uavfl.client import doorbell
from uavfl.client.doorbell import Doorbell, Ringer

pytestmark = pytest.mark.skipif(not doorbell.AVAILABLE, reason="abstract Unix sockets: Linux")


@pytest.fixture
def bell() -> Iterator[Doorbell]:
    b = Doorbell(doorbell.new_name())
    yield b
    b.close()


def test_a_ring_before_the_wait_is_kept_and_one_wait_takes_every_ring(bell: Doorbell) -> None:
    ringer = Ringer(bell.name)
    for _ in range(3):  # three tasks stored while the executor was busy
        ringer.ring()
    assert bell.wait(5.0) is True  # at once: the rings were queued
    assert bell.wait(0.05) is False  # all three answered by the one poll
    assert bell.rings == 1


def test_a_ring_wakes_a_wait_in_progress(bell: Doorbell) -> None:
    threading.Timer(0.2, Ringer(bell.name).ring).start()
    t0 = time.monotonic()
    assert bell.wait(30.0) is True
    assert time.monotonic() - t0 < 10.0  # woken, not timed out


def test_without_a_ring_the_wait_times_out(bell: Doorbell) -> None:
    t0 = time.monotonic()
    assert bell.wait(0.2) is False
    assert time.monotonic() - t0 >= 0.19


def test_an_interrupt_from_a_signal_handler_ends_the_wait(bell: Doorbell) -> None:
    old = signal.signal(signal.SIGALRM, lambda *_: bell.interrupt())
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        t0 = time.monotonic()
        assert bell.wait(30.0) is False  # a stop, not a ring
        assert time.monotonic() - t0 < 10.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_ringing_nobody_never_raises_and_a_name_is_one_executors_own() -> None:
    Ringer(doorbell.new_name()).ring()  # no executor bound yet: it polls when it starts
    assert doorbell.new_name() != doorbell.new_name()
    b = Doorbell(doorbell.new_name())
    try:
        with pytest.raises(OSError):  # a second executor on the same bell is refused
            Doorbell(b.name)
    finally:
        b.close()


def test_the_executor_polls_when_rung_and_stops_at_once() -> None:
    """serve(): with polls 30 s apart, only a ring can bring the second poll within seconds,
    and a stop request ends the wait at once (no SuperNode needed: the poll is recorded)."""
    from uavfl.client.executor import WarmExecutor

    polls: list[float] = []

    class Recording(WarmExecutor):
        def poll_once(self) -> bool:
            polls.append(time.monotonic())
            return False

    name = doorbell.new_name()
    ex = Recording("127.0.0.1:9", poll_min_s=30.0, poll_max_s=30.0, doorbell=name)
    server = threading.Thread(target=ex.serve, daemon=True)
    server.start()
    try:
        deadline = time.monotonic() + 10
        while not polls and time.monotonic() < deadline:  # the first poll, at start
            time.sleep(0.01)
        Ringer(name).ring()
        while len(polls) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(polls) == 2, "the ring did not bring a poll"
        assert polls[1] - polls[0] < 10.0
        t0 = time.monotonic()
        ex.request_stop()
        server.join(10.0)
        assert not server.is_alive() and time.monotonic() - t0 < 5.0
    finally:
        ex.request_stop()
        ex.close()


def test_an_unusable_doorbell_leaves_the_executor_polling(caplog: pytest.LogCaptureFixture) -> None:
    from uavfl.client.executor import WarmExecutor

    taken = Doorbell(doorbell.new_name())
    try:
        with caplog.at_level("WARNING", logger="uavfl.executor"):
            ex = WarmExecutor("127.0.0.1:9", doorbell=taken.name)
        assert ex.doorbell is None
        assert "polling only" in caplog.text
        ex.close()
    finally:
        taken.close()
