"""Ports a local run hands out: never the same one twice."""

from __future__ import annotations

from unittest import mock

import pytest

from uavfl.common.errors import LaunchError
from uavfl.server import launcher


def test_distinct_free_port_never_hands_out_a_taken_port() -> None:
    taken = {5000}
    offered = iter([5000, 5001, 5001, 5000, 5002])
    with mock.patch.object(launcher, "free_port", lambda: next(offered)):
        assert launcher.distinct_free_port(taken) == 5001
        assert launcher.distinct_free_port(taken) == 5002
    assert taken == {5000, 5001, 5002}
    with (
        mock.patch.object(launcher, "free_port", lambda: 5000),
        pytest.raises(LaunchError, match="no free port"),
    ):
        launcher.distinct_free_port(taken, tries=3)
