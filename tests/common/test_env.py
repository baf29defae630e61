"""One place reads UAVFL_* variables (common/env.py); one stop-a-process helper; one area test."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import tokenize
from pathlib import Path

import numpy as np
import pytest

from uavfl.common import env
from uavfl.common.area import inside_area
from uavfl.common.errors import ConfigError
from uavfl.common.files import writable_dir
from uavfl.common.processes import stop

REPO = Path(__file__).resolve().parents[2]


def test_accessors_read_the_environment_at_call_time(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(env.CACHE, raising=False)
    assert env.cache_dir() == Path.home() / ".cache" / "uavfl"
    monkeypatch.setenv(env.CACHE, "")  # empty means unset, not the current folder
    assert env.cache_dir() == Path.home() / ".cache" / "uavfl"
    monkeypatch.setenv(env.CACHE, "/x/y")
    assert env.cache_dir() == Path("/x/y")
    monkeypatch.setenv(env.NODE_FOLLOW_PARENT, "0")
    assert not env.follows_parent()
    monkeypatch.setenv(env.NODE_FOLLOW_PARENT, "1")
    assert env.follows_parent()
    monkeypatch.setenv(env.LOG_LEVEL, "debug")
    assert env.log_level() == "DEBUG"
    monkeypatch.setenv(env.UAV_ID, "7")
    assert env.uav_id() == 7
    monkeypatch.setenv(env.UAV_ID, "seven")
    with pytest.raises(ConfigError, match="UAVFL_UAV_ID"):
        env.uav_id()
    monkeypatch.delenv(env.LOAD_QUERIES, raising=False)
    with pytest.raises(ConfigError, match="bench.load"):
        env.load_queries()


def test_no_module_reads_a_uavfl_variable_by_hand() -> None:
    """os.environ / os.getenv with a UAVFL_ name outside common/env.py (setting one for a child
    process through env's name constants is fine: that is not a read)."""
    name = r"""(["']UAVFL_\w*["']|\w*_ENV|ENV_VAR)"""  # a literal, or a constant holding one
    read = re.compile(rf"(environ\.get\(|getenv\()\s*{name}|environ\[\s*{name}\s*\](?!\s*=[^=])")
    offenders = set()
    for d in ("common", "client", "server", "planner", "study", "uavfl", "bench", "scripts"):
        for path in (REPO / d).rglob("*.py"):
            rel = path.relative_to(REPO).as_posix()
            if rel != "common/env.py" and read.search(path.read_text()):
                offenders.add(rel)
    assert not offenders, sorted(offenders)


# A string that is a UAVFL_ name itself ("UAVFL_X", or f"UAVFL_{...}"), not prose naming one.
_NAME_LITERAL = re.compile(r"""^[rbfRBF]*(["']|\"\"\"|''')UAVFL_[A-Z0-9_]*(["'{]|$)""")


def test_the_package_spells_uavfl_names_only_in_common_env() -> None:
    """Readers and writers alike use common/env.py's name constants (`env.UAV_ID`,
    `env.SETTINGS_PREFIX + NAME`), so each name is defined once; help texts may name them."""
    offenders = []
    for d in ("common", "client", "server", "planner", "study", "uavfl"):
        for path in (REPO / d).rglob("*.py"):
            rel = path.relative_to(REPO).as_posix()
            if rel == "common/env.py":
                continue
            with path.open("rb") as f:
                for tok in tokenize.tokenize(f.readline):
                    fstart = getattr(tokenize, "FSTRING_START", None)
                    if tok.type in (tokenize.STRING, fstart) and _NAME_LITERAL.match(tok.string):
                        offenders.append(f"{rel}:{tok.start[0]}: {tok.string}")
    assert not offenders, offenders


def test_stop_terminates_and_kills_what_ignores_sigterm() -> None:
    polite = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    stubborn = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('ready', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
    )
    try:
        assert stubborn.stdout is not None and stubborn.stdout.readline() == b"ready\n"
        stop(polite, stubborn, grace_s=1.0)
        assert polite.returncode == -signal.SIGTERM
        assert stubborn.returncode == -signal.SIGKILL
        stop(polite)  # already gone: nothing to do, no error
    finally:
        for p in (polite, stubborn):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_inside_area_is_the_closed_rectangle_without_nan() -> None:
    pts = np.array([[0, 0], [10, 5], [10.0001, 5], [-1e-9, 1], [np.nan, 1], [5, np.inf]])
    assert inside_area(pts, 10.0, 5.0).tolist() == [True, True, False, False, False, False]
    assert bool(inside_area(np.array([3.0, 4.0]), 10.0, 5.0))


def test_writable_dir(tmp_path: Path) -> None:
    assert writable_dir(tmp_path / "new" / "sub")
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert not writable_dir(blocker / "sub")  # a path under a file cannot be made
