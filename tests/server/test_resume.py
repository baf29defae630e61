"""A run survives crashes: the launcher SIGKILLed, the SuperLink killed, a UAV killed.

Real processes on 127.0.0.1. Every wait is bounded in time; every process a test starts by
hand is stopped by PID in `finally`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import identify
from uavfl.client.uav import UAV
from uavfl.common.modelfile import load_model
from uavfl.common.processes import descendants, stop
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import load_scenario
from uavfl.server.evaluate import Evaluator
from uavfl.server.launcher import LocalFederation, free_port
from uavfl.server.local_run import train_local
from uavfl.server.output import read_metrics
from uavfl.server.superlink import SUPERLINK_CMD
from uavfl.study import emulate

pytestmark = pytest.mark.federation

U, R, M = 3, 5, 100
TRAIN = [
    sys.executable, "-m", "uavfl", "train", "--uavs", str(U), "--rounds", str(R),
    "--local-steps", "3", "--measurements", str(M), "--eval-grid", "12", "--eval-draws", "100",
    "--round-timeout", "60", "--node-wait-timeout", "90", "--seed", "4",
]  # fmt: skip


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.2)


def _stop(proc: subprocess.Popen[bytes], extra: set[int]) -> None:
    """Kill what a test started (the launcher and every descendant seen) by PID."""
    for pid in [proc.pid, *extra]:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    proc.wait(timeout=10)


def _reference_logs(tmp: Path, rounds: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every UAV's training and held-out data after `rounds` uninterrupted rounds (flights and
    fading streams are deterministic)."""
    scn = load_scenario(None)
    out = []
    for u in range(U):
        uav = UAV(scn, u, U, tmp / f"ref-{u}", seed=4)
        for r in range(1, rounds + 1):
            uav.measure(M, r, RunSettings().holdout_every)
        held = uav.holdout.log
        out.append(
            (
                np.column_stack([uav.log.xy, uav.log.labels]),
                np.column_stack([held.xy, held.labels]),
            )
        )
    return out


def test_launcher_killed_mid_round_orphans_nothing_and_resume_completes_the_run(
    tmp_path: Path, leftover_processes: Any, alone: Any
) -> None:
    out = tmp_path / "run"
    with alone():  # the 10 s bound is the issue's: other tests' processes would stretch it
        launcher = subprocess.Popen(
            [*TRAIN, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        seen: set[int] = set()
        try:
            _wait(lambda: len(read_metrics(out)) >= 2, 300, "round 2")
            time.sleep(0.5)  # mid-round 3
            seen = descendants(launcher.pid)
            assert seen, "the launcher started no processes?"
            ids = identify(seen)  # reported while alive too, whether they name the folder or not
            launcher.kill()  # SIGKILL: no cleanup code of the launcher runs
            launcher.wait(timeout=10)
            t0 = time.monotonic()
            while leftover_processes(str(out), ids) and time.monotonic() - t0 < 10:
                time.sleep(0.2)
            stopped_s = time.monotonic() - t0
            left = leftover_processes(str(out), ids)
            if left:  # say which and how long they take (bounded), then fail
                while leftover_processes(str(out), ids) and time.monotonic() - t0 < 40:
                    time.sleep(0.5)
                gone = "all gone" if not leftover_processes(str(out), ids) else "still there"
                raise AssertionError(
                    f"not stopped within 10 s of the launcher's SIGKILL ({gone} at "
                    f"{time.monotonic() - t0:.1f} s): "
                    + "; ".join(c.decode()[:120] for _, c in left)
                )
            done_before = len(read_metrics(out))
            assert 2 <= done_before < R
        finally:
            _stop(launcher, seen)
    print(f"every process stopped {stopped_s:.1f} s after the launcher's SIGKILL")

    resumed = subprocess.run(
        [sys.executable, "-m", "uavfl", "train", "--resume", str(out)],
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    rows = read_metrics(out)
    assert [r["round"] for r in rows] == list(range(1, R + 1))  # contiguous, none twice
    # the learning-rate schedule went on where it stopped (cosine over R rounds)
    rs = RunSettings.from_mapping(json.loads((out / "run.json").read_text())["run_config"])
    assert [r["learning_rate"] for r in rows] == pytest.approx(
        [rs.learning_rate_at(k) for k in range(1, R + 1)]
    )
    # every UAV's data: exactly the rows of an uninterrupted flight, none lost or duplicated
    scn = load_scenario(None)
    # ... and so is every UAV's held-out log (contiguous: none lost or duplicated either)
    for u, (ref, ref_held) in enumerate(_reference_logs(tmp_path, R)):
        uav = UAV(scn, u, U, out / "uavs" / f"uav-{u:02d}", seed=4)
        assert len(uav.log) == R * M
        np.testing.assert_array_equal(np.column_stack([uav.log.xy, uav.log.labels]), ref)
        held = uav.holdout.log
        assert len(held) == R * M // 5
        np.testing.assert_array_equal(np.column_stack([held.xy, held.labels]), ref_held)
    _, meta = load_model(out / "global_model.safetensors")
    assert meta.calibration is not None and meta.calibration.round == R
    assert meta.calibration.count == U * R * M // 5 == rows[-1]["holdout_count"]
    assert rows[-1]["uavs_answered"] == U
    assert leftover_processes(str(out)) == []

    # ... and the model is an uninterrupted run's: the same run in-process (study.emulate,
    # shown equal to a deployment run by test_the_in_process_emulation_is_the_deployment_run;
    # a deployment run here gave the resumed MAE to 1.5e-6), round by round. A UAV that had
    # trained the round in hand before the kill trains it again on the same mini-batches
    # (client/uav.py; on the CI run of 2fc9e8a rounds 4-5 were 0.8% off before that).
    maes: list[float] = []
    ev = Evaluator(scn, rs.eval_grid, rs.eval_draws)
    ref = emulate.federated(
        scn,
        rs,
        tmp_path / "ref",
        on_weights=lambda _r, spec, w: maes.append(ev.errors(spec, w)["mae"]),
    )
    assert [r["train_loss"] for r in rows] == pytest.approx(ref.losses, rel=1e-4)
    assert [r["mae"] for r in rows] == pytest.approx(maes, abs=1e-3)


def test_superlink_killed_stops_train_in_seconds_naming_resume(
    tmp_path: Path, leftover_processes: Any, alone: Any
) -> None:
    out = tmp_path / "sl"
    with alone():  # the issue's "within seconds": other tests' processes would stretch it
        launcher = subprocess.Popen(
            [*TRAIN, "--rounds", "50", "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        seen: set[int] = set()
        try:
            _wait(lambda: len(read_metrics(out)) >= 1, 300, "round 1")
            seen = descendants(launcher.pid)
            superlink = [
                p
                for p in seen
                if SUPERLINK_CMD[-1].encode()
                in Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")
            ]
            assert len(superlink) == 1
            os.kill(superlink[0], signal.SIGKILL)
            t0 = time.monotonic()
            _, err = launcher.communicate(timeout=60)
            took = time.monotonic() - t0
            assert took < 20, f"uavfl train took {took:.1f} s to stop"
            assert launcher.returncode == 2
            last = err.strip().splitlines()[-1]
            assert f"--resume {out}" in last, err[-1500:]
            _wait(lambda: not leftover_processes(str(out)), 10, "every process to stop")
        finally:
            _stop(launcher, seen)


def test_a_killed_uav_restarted_by_hand_rejoins(tmp_path: Path, leftover_processes: Any) -> None:
    out = tmp_path / "rejoin"
    rs = RunSettings(
        num_uavs=3,
        num_server_rounds=7,
        min_uavs=2,
        local_steps=2,
        measurements_per_round=100,
        eval_grid=10,
        eval_draws=50,
        round_timeout=20.0,
        node_wait_timeout=60.0,
        out_dir=str(out),
    )
    feds: list[LocalFederation] = []
    restarted: list[subprocess.Popen[bytes]] = []

    def kill_and_restart_uav_2(row: dict[str, Any]) -> None:
        if row["round"] != 1:
            return
        fed = feds[0]
        victim = next(p for p in fed.uav_procs() if p.uav_id == 2)
        os.killpg(victim.popen.pid, signal.SIGKILL)
        victim.popen.wait(timeout=10)
        cmd = [
            sys.executable, "-m", "uavfl", "node", "--superlink", fed.address,
            "--uav-id", "2", "--num-uavs", "3", "--data-dir", str(out / "uavs" / "uav-02"),
            "--port", str(free_port()), "--seed", str(rs.seed),
        ]  # fmt: skip
        log = open(out / "logs" / "uav-02-restarted.log", "ab")  # noqa: SIM115
        restarted.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))

    try:
        res = train_local(rs, on_round=kill_and_restart_uav_2, on_started=feds.append)
    finally:
        for p in restarted:
            tree = descendants(p.pid)
            stop(p, grace_s=20, kill_wait_s=10)
            for pid in tree:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)
    rows = res.rows
    assert [r["round"] for r in rows] == list(range(1, 8))
    assert rows[0]["uavs_answered"] == 3
    back = [r["round"] for r in rows[1:] if "2" in r["uav_examples"]]
    assert back, [r["uav_examples"] for r in rows]
    # it rejoined with its log intact: its m_u went on from where it was
    first_back = next(r for r in rows if r["round"] == back[0])
    assert first_back["uav_examples"]["2"] > rows[0]["uav_examples"]["2"]
    _wait(lambda: not leftover_processes(str(out)), 15, "every process to stop")


def test_resume_point_of_an_output_folder(tmp_path: Path) -> None:
    """Fresh -> (0, None); rows 1..k + model k -> (k, model); a torn last row is cut off;
    other settings, gaps in the rounds or no model of round k are refused, saying why."""
    from uavfl.common.errors import FederationError
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.modelfile import ModelMeta
    from uavfl.server.output import OutputFolder

    out = OutputFolder(tmp_path)
    cfg = RunSettings(out_dir=str(tmp_path)).to_run_config()
    assert out.resume_point(cfg) == (0, None)
    out.write_run_info({"run_config": cfg})
    spec = ModelSpec(width_m=1000.0, length_m=1000.0)
    w = get_weights(build_model(spec, init_seed=1))
    for k in (1, 2):
        meta = ModelMeta(round=k, scenario_name="s", scenario_sha256="x", spec=spec, metrics={})
        out.save_round(w, meta, keep_round_file=True)
        out.append_metrics({"round": k})
    with open(out.metrics_path, "ab") as fh:
        fh.write(b'{"round": 3, "torn')
    done, weights = out.resume_point(cfg)
    assert done == 2 and weights is not None
    np.testing.assert_array_equal(weights[next(iter(w))], w[next(iter(w))])
    assert out.metrics_path.read_bytes().endswith(b"}\n")  # the torn row is gone
    with pytest.raises(FederationError, match="other settings .*num-server-rounds"):
        out.resume_point({**cfg, "num-server-rounds": 99})
    out.latest.unlink()
    out.round_path(2).unlink()
    with pytest.raises(FederationError, match="no model file of round 2"):
        out.resume_point(cfg)
    out.append_metrics({"round": 4})
    with pytest.raises(FederationError, match="not 1..4"):
        out.resume_point(cfg)


def test_a_pending_round_is_found_only_whole_and_right_after_the_last_one(tmp_path: Path) -> None:
    """The checkpoint of a round aggregated but not evaluated: round last + 1 only, and a torn
    or mismatched pair of files counts as no checkpoint (that round was not pushed further)."""
    from uavfl.common.model import ModelSpec, build_model, get_weights
    from uavfl.common.modelfile import ModelMeta
    from uavfl.server.output import PENDING_MODEL, PENDING_ROW, OutputFolder

    out = OutputFolder(tmp_path)
    assert out.pending_round(0) is None
    spec = ModelSpec(width_m=1000.0, length_m=1000.0)
    w = get_weights(build_model(spec, init_seed=1))
    meta = ModelMeta(round=3, scenario_name="s", scenario_sha256="x", spec=spec, metrics={})
    out.save_pending(w, meta, {"round": 3, "train_loss": 0.5})
    found = out.pending_round(2)
    assert found is not None and found[1] == {"round": 3, "train_loss": 0.5}
    np.testing.assert_array_equal(found[0][next(iter(w))], w[next(iter(w))])
    assert out.pending_round(3) is None and out.pending_round(1) is None
    (tmp_path / PENDING_ROW).write_text('{"round": 3, "ro')  # torn
    assert out.pending_round(2) is None
    (tmp_path / PENDING_ROW).write_text('{"round": 4, "row": {}}')  # not the model's round
    assert out.pending_round(3) is None
    (tmp_path / PENDING_MODEL).write_bytes(b"not a model")
    assert out.pending_round(2) is None
    out.clear_pending()
    assert not (tmp_path / PENDING_MODEL).exists() and not (tmp_path / PENDING_ROW).exists()
    out.clear_pending()  # nothing there: no error
