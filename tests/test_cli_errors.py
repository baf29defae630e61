"""Every subcommand's user-facing failures: a non-zero exit and one line that says what to do."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.runconfig import RunSettings
from uavfl.common.train_options import TRAIN_OPTIONS
from uavfl.study.cli_reproduce import STUDY_OPTIONS
from uavfl.study.config import StudyConfig


def uavfl_process(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The real entry point in its own process (`python -m uavfl`)."""
    return subprocess.run(
        [sys.executable, "-m", "uavfl", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )


def assert_one_line_error(proc: Any, *needles: str) -> str:
    """Exit code 2, no traceback, and exactly one error line on stderr, which is the last."""
    err = proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stdout, err)
    assert "Traceback" not in err and "Traceback" not in proc.stdout, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ": error: " in ln]
    assert len(errors) == 1 and lines[-1] == errors[0], err
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield int(s.getsockname()[1])


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    corrupt = tmp_path / "corrupt.toml"
    corrupt.write_text("num-uavs = [unclosed\n")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("num-uavz = 3\n")
    wrong_type = tmp_path / "wrong.toml"
    wrong_type.write_text('local-steps = "ten"\n')
    bad_scenario = tmp_path / "scenario.toml"
    bad_scenario.write_text('name = "x"\n[area]\nwidth_m = -5\n')
    return {
        "corrupt": corrupt,
        "unknown": unknown,
        "wrong": wrong_type,
        "scenario": bad_scenario,
        "missing": tmp_path / "nothing-here.toml",
    }


@pytest.mark.parametrize("command", ["train", "demo", "submit"])
def test_training_commands_refuse_bad_flags_and_files(
    uavfl: Any, command: str, tmp_path: Path, files: dict[str, Path]
) -> None:
    extra = ["--superlink", "127.0.0.1:1"] if command == "submit" else []
    cases = [
        (["--uavs", "three"], ["--uavs", "integer"]),
        (["--lr", "nan"], ["--lr", "finite"]),
        (["--uavs", "0"], ["num-uavs must be >= 1"]),
        (["--optimizer", "lbfgs"], ["optimizer must be one of"]),
        (["--config", str(files["missing"])], ["no such file"]),
        (["--config", str(files["corrupt"])], ["not valid TOML"]),
        (["--config", str(files["unknown"])], ["unknown key", "num-uavz"]),
        (["--config", str(files["wrong"])], ["local-steps", "integer"]),
        (["--no-such-flag"], ["unrecognized arguments", "--help"]),
    ]
    if command != "submit":
        cases.append((["--scenario", str(files["scenario"])], ["width_m"]))
    for args, needles in cases:
        proc = uavfl(command, *extra, *args, "--out", str(tmp_path / "out"), cwd=tmp_path)
        assert_one_line_error(proc, *needles)
    assert not (tmp_path / "out").exists()  # nothing was started for a bad command line


def test_train_on_a_taken_port(uavfl: Any, tmp_path: Path, taken_port: int) -> None:
    proc = uavfl(
        "train", "--uavs", "1", "--superlink-port", str(taken_port), "--out", "o", cwd=tmp_path
    )
    assert_one_line_error(proc, f"port {taken_port}", "taken", "--superlink-port")


def test_submit_to_an_unreachable_superlink(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])  # bound, never listening: nothing answers there
        proc = uavfl_process(
            "submit", "--superlink", f"127.0.0.1:{port}", "--rounds", "1", cwd=tmp_path
        )
    assert_one_line_error(proc, f"127.0.0.1:{port}", "check that it is up")


def test_node_refuses_bad_identity_and_data_dir(uavfl: Any, tmp_path: Path) -> None:
    base = ["node", "--superlink", "127.0.0.1:1", "--num-uavs", "2"]
    proc = uavfl(*base, "--uav-id", "5", "--data-dir", str(tmp_path / "d"), cwd=tmp_path)
    assert_one_line_error(proc, "--uav-id 5", "[0, 2)")
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    proc = uavfl(*base, "--uav-id", "0", "--data-dir", str(blocker / "sub"), cwd=tmp_path)
    assert_one_line_error(proc, "--data-dir", "cannot create")
    proc = uavfl(*base, "--uav-id", "0", "--data-dir", "d", "--auth-supernode-private-key", "k",
                 cwd=tmp_path)  # fmt: skip
    assert_one_line_error(proc, "needs TLS")


def test_serve_refuses_taken_port_bad_settings_and_scenario(
    uavfl: Any, tmp_path: Path, taken_port: int, files: dict[str, Path]
) -> None:
    proc = uavfl("serve", "--model", "m", "--port", str(taken_port), cwd=tmp_path)
    assert_one_line_error(proc, str(taken_port), "pick another --port")
    proc = uavfl("serve", "--model", "m", "--raster-m", "-1", "--port", "0", cwd=tmp_path)
    assert_one_line_error(proc, "bad setting", "raster_m")
    proc = uavfl("serve", "--model", "m", "--port", "0", "--scenario", str(files["scenario"]),
                 cwd=tmp_path)  # fmt: skip
    assert_one_line_error(proc, "width_m")


def test_plan_against_nothing_and_with_bad_flags(uavfl: Any, tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
        args = ["plan", "--url", f"http://127.0.0.1:{port}", "--start", "0", "0"]
        proc = uavfl(*args, "--goal", "1", "1", "--p0", "0.3", cwd=tmp_path)
    assert_one_line_error(proc, "cannot reach the planning service", "uavfl serve")
    proc = uavfl("plan", "--start", "0", "0", "--goal", "1", "1", "--p0", "x", cwd=tmp_path)
    assert_one_line_error(proc, "--p0", "--help")


def test_demo_refuses_p0_outside_the_unit_interval(uavfl: Any, tmp_path: Path) -> None:
    proc = uavfl("demo", "--p0", "1.5", "--out", "o", cwd=tmp_path)
    assert_one_line_error(proc, "--p0 must be in (0, 1)")


def test_reproduce_refuses_bad_flags_and_files(
    uavfl: Any, tmp_path: Path, files: dict[str, Path]
) -> None:
    out = str(tmp_path / "r")
    cases = [
        (["--p0s", "0.2,abc"], ["--p0s", "number"]),
        (["--config", str(files["corrupt"])], ["not valid TOML"]),
        (["--config", str(files["unknown"])], ["unknown key"]),
        (["--pairs", "-3"], []),
    ]
    for args, needles in cases:
        assert_one_line_error(uavfl("reproduce", "--out", out, *args, cwd=tmp_path), *needles)
    assert_one_line_error(uavfl("reproduce", cwd=tmp_path), "--out")


def test_flag_tables_name_real_keys() -> None:
    """Every flag maps to a field of its config, with a distinct flag name."""
    for options, config in (
        (TRAIN_OPTIONS, RunSettings()),
        (STUDY_OPTIONS, StudyConfig(Path("."), Path("."))),
    ):
        for opt in options:
            assert hasattr(config, opt.field), opt.key
        assert len({o.flag for o in options}) == len(options)
