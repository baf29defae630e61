"""End-to-end federation: a real SuperLink and real SuperNode processes on 127.0.0.1.

In the shared 3-UAV run, UAVs 1 and 2 flew before it: their own data logs already hold 300
and 700 measurements (as a UAV restarted mid-mission resumes its log), so the UAVs' m_u differ
every round and the m_u-weighted FedAvg is told apart from the plain mean of the updates.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from safetensors import safe_open

from uavfl.client.holdout import committed_holdout
from uavfl.client.uav import UAV
from uavfl.common.calibration import AnchorGrid, add_sums, residual_sums
from uavfl.common.model import predict_outage
from uavfl.common.modelfile import decode_model, load_model
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import load_scenario
from uavfl.server.evaluate import Evaluator
from uavfl.server.launcher import LaunchError, LocalFederation
from uavfl.server.local_run import train_local
from uavfl.server.output import OutputFolder, read_metrics
from uavfl.study import emulate

pytestmark = pytest.mark.federation

SMALL = dict(
    # held-out bits only: these tests check the kernel bound's sums exactly (the default
    # held-out RSRP report and its conformal bound: test_rsrp_federation.py, test_demo.py)
    holdout_report="link",
    local_steps=3,
    measurements_per_round=200,
    eval_grid=16,
    eval_draws=200,
    round_timeout=60.0,
    node_wait_timeout=60.0,
)


def _fault_settings(
    out: Path, uavs: int, rounds: int, min_uavs: int, timeout: float
) -> RunSettings:
    """A small run that tolerates (or not) lost UAVs, with a short round timeout."""
    return RunSettings(
        num_uavs=uavs,
        num_server_rounds=rounds,
        min_uavs=min_uavs,
        out_dir=str(out),
        **{**SMALL, "round_timeout": timeout},
    )


# Measurements in a UAV's data log before the run (UAV id -> count); 200 more come each round.
PREFLOWN = {0: 0, 1: 300, 2: 700}
# Deployment vs simulation vs Flower's SuperExec: the UAVs compute the same updates, but FedAvg
# sums them in the order the replies arrive, and float32 addition is not associative; so the
# models agree to float32 rounding, not bit for bit (measured: max |difference| 7e-9 after
# round 1, 2.2e-7 after round 2, whose training starts from the rounded round-1 model). atol
# covers weights near zero, where the relative difference of a rounding is large.
SAME_MODEL = dict(rtol=1e-5, atol=1e-6)


def _preflown(out: Path, rs: RunSettings) -> Path:
    """Fill the UAVs' data folders as if they had flown PREFLOWN[u] steps before this run."""
    scn = load_scenario(rs.scenario or None)
    for uav, n in PREFLOWN.items():
        UAV(scn, uav, rs.num_uavs, out / "uavs" / f"uav-{uav:02d}", seed=rs.seed).measure(n)
    return out


def _weights(path: Path) -> dict[str, np.ndarray]:
    model, _ = load_model(path)
    return {k: v.detach().numpy() for k, v in model.state_dict().items()}


def _assert_same_models(a: Path, b: Path, rounds: int) -> None:
    """The per-round model files and the latest model of two runs agree (SAME_MODEL)."""
    files = [f"models/round-{r:04d}.safetensors" for r in range(1, rounds + 1)]
    for name in [*files, "global_model.safetensors"]:
        wa, wb = _weights(a / name), _weights(b / name)
        assert wa.keys() == wb.keys()
        for k in wa:
            np.testing.assert_allclose(wb[k], wa[k], **SAME_MODEL, err_msg=f"{name} {k}")


def _updates(out: Path, r: int) -> list[tuple[int, dict[str, np.ndarray]]]:
    found = []
    for path in sorted(out.glob(f"uavs/uav-*/updates/round-{r:04d}.safetensors")):
        with safe_open(str(path), framework="numpy") as f:
            m_u = int(f.metadata()["num_examples"])
            found.append((m_u, {k: f.get_tensor(k) for k in f.keys()}))  # noqa: SIM118
    return found


@pytest.fixture(scope="module")
def deployment_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("fed") / "run"
    rs = RunSettings(num_uavs=3, num_server_rounds=2, out_dir=str(out), seed=3, **SMALL)
    _preflown(out, rs)
    events: list[str] = []
    res = train_local(rs, "deployment", keep_updates=True, on_event=events.append)
    return res, rs, events


def test_a_model_file_per_round(deployment_run: Any) -> None:
    res, rs, _ = deployment_run
    assert [r["round"] for r in res.rows] == [1, 2]
    for r in (1, 2):
        _, meta = load_model(res.out_dir / "models" / f"round-{r:04d}.safetensors")
        assert meta.round == r and meta.scenario_name == "paper-18"
    _, latest = load_model(res.out_dir / "global_model.safetensors")
    assert latest.round == 2 and latest.version == res.rows[-1]["model_version"]
    for row in res.rows:
        assert 0 < row["mae"] < 1 and 0 < row["brier"] < 1 and row["cross_entropy"] > 0
        assert row["uavs_answered"] == 3 and row["lost_uavs"] == []


def _assert_calibrated(out: Path, rs: RunSettings, uavs: list[int], rounds: list[int]) -> None:
    """Round r's model file carries the Calibration of its own weights over the held-out rows
    the UAVs `uavs` committed by round r: count = their rows (read from their holdout logs),
    and the sums = the sum of each UAV's sums recomputed from its log with that model (nothing
    lost, nothing counted twice)."""
    scn = load_scenario(rs.scenario or None)
    grid = AnchorGrid(scn.width_m, scn.length_m, rs.calibration_cell)
    for r in rounds:
        model, meta = load_model(out / "models" / f"round-{r:04d}.safetensors")
        cal = meta.calibration
        assert cal is not None and cal.round == r and cal.grid == grid
        parts, count = [], 0
        for u in uavs:
            xy, labels = committed_holdout(out / "uavs" / f"uav-{u:02d}", r)
            count += len(xy)
            pred = predict_outage(model, xy)
            parts.append(residual_sums(xy, 1.0 - labels, pred, grid, rs.calibration_bandwidth))
        assert cal.count == count > 0
        want = add_sums(parts)
        for k in want:
            np.testing.assert_allclose(cal.sums[k], want[k], rtol=1e-6, atol=1e-9, err_msg=k)
        row = next(x for x in read_metrics(out) if x["round"] == r)
        assert row["holdout_count"] == count and row["evaluate_uavs_answered"] == len(uavs)
        assert 0 < row["holdout_brier"] < 1 and 0 <= row["holdout_ece"] < 1


def test_each_uav_data_set_grew_between_rounds(deployment_run: Any) -> None:
    res, rs, _ = deployment_run
    per_round = [row["uav_examples"] for row in res.rows]
    assert set(per_round[0]) == {"0", "1", "2"}
    for uav, before in PREFLOWN.items():
        assert per_round[0][str(uav)] == before + 200 and per_round[1][str(uav)] == before + 400
    for i, before in PREFLOWN.items():  # on each UAV's own storage, not only in what it reported
        rows = (res.out_dir / "uavs" / f"uav-{i:02d}" / "measurements.bin").stat().st_size // 12
        assert rows == before + 400
        held = (res.out_dir / "uavs" / f"uav-{i:02d}" / "holdout" / "measurements.bin").stat()
        assert held.st_size // 12 == 400 // rs.holdout_every  # every 5th new position


def test_every_model_file_carries_the_calibration_of_its_own_weights(deployment_run: Any) -> None:
    res, rs, _ = deployment_run
    assert rs.holdout_every == 5  # the default
    _assert_calibrated(res.out_dir, rs, [0, 1, 2], [1, 2])
    _, latest = load_model(res.out_dir / "global_model.safetensors")
    assert latest.calibration is not None and latest.calibration.round == 2
    rel = json.loads((res.out_dir / "reliability.json").read_text())
    assert rel["round"] == 2 and rel["count"] == res.rows[-1]["holdout_count"]
    assert sum(b["count"] for b in rel["bins"]) == rel["count"]


def test_a_round_aggregated_but_not_evaluated_before_a_crash_is_evaluated_on_resume(
    deployment_run: Any, tmp_path: Path, leftover_processes: Any
) -> None:
    """A round's held-out sums come with the next round's replies, so a crash can fall between
    its aggregation and its calibration. Its checkpoint (written before any later message went
    out) is what a resume starts from: the round is evaluated then, not trained again."""
    res, rs, _ = deployment_run
    out = tmp_path / "crashed"
    shutil.copytree(res.out_dir, out, ignore=shutil.ignore_patterns("*.sock", ".flwr"))
    folder = OutputFolder(out)
    rows = read_metrics(out)
    weights_2, meta_2 = decode_model(folder.round_path(2).read_bytes())
    # the folder as a crash after round 2's aggregation leaves it
    row_2 = {k: v for k, v in rows[1].items() if not k.startswith(("holdout", "evaluate"))}
    folder.save_pending(weights_2, replace(meta_2, calibration=None), row_2)
    folder.metrics_path.write_text(json.dumps(rows[0]) + "\n")
    shutil.copy(folder.round_path(1), folder.latest)
    folder.round_path(2).unlink()

    again = train_local(replace(rs, out_dir=str(out)), "deployment", resume=True)
    assert [r["round"] for r in again.rows] == [1, 2]
    assert again.rows[1]["train_loss"] == rows[1]["train_loss"]  # not trained again
    assert again.rows[1]["uav_examples"] == rows[1]["uav_examples"]
    _assert_calibrated(out, rs, [0, 1, 2], [2])
    weights, _ = decode_model(folder.latest.read_bytes())
    for k in weights_2:
        np.testing.assert_array_equal(weights[k], weights_2[k])
    for u in range(3):  # no UAV measured anything more
        log = out / "uavs" / f"uav-{u:02d}" / "measurements.bin"
        assert log.stat().st_size == (res.out_dir / log.relative_to(out)).stat().st_size
    assert not (out / "pending_round.json").exists()  # dropped once round 2's row is written
    assert leftover_processes(str(out)) == []


def test_global_model_is_the_m_u_weighted_mean(deployment_run: Any) -> None:
    """The round model equals sum(m_u / M * w_u) of what the UAVs sent, not their plain mean."""
    res, _, _ = deployment_run
    for r in (1, 2):
        updates = _updates(res.out_dir, r)  # UAV 0, 1, 2: (m_u, weights) as each one sent them
        m = [m_u for m_u, _ in updates]
        assert m == [before + 200 * r for before in PREFLOWN.values()]  # unequal m_u
        total = sum(m)
        assert total == res.rows[r - 1]["num_examples"]
        got = _weights(res.out_dir / "models" / f"round-{r:04d}.safetensors")
        gap_to_weighted = gap_to_plain = 0.0
        for k, v in got.items():
            want = sum(m_u / total * w[k].astype(np.float64) for m_u, w in updates)
            plain = sum(w[k].astype(np.float64) for _, w in updates) / len(updates)
            gap_to_weighted = max(gap_to_weighted, float(np.abs(v - want).max()))
            gap_to_plain = max(gap_to_plain, float(np.abs(v - plain).max()))
        # float32 aggregation of float32 updates: within 1e-6 of the exact weighted mean
        # (measured 1e-8) ...
        assert gap_to_weighted <= 1e-6, (r, gap_to_weighted)
        # ... and >= 100x that away from the plain mean (measured 4e-3 in round 1, 3e-4 in
        # round 2, where the cosine schedule is at lr-final), so the weighting is what is checked
        assert gap_to_plain >= 1e-4, (r, gap_to_plain)


def test_no_process_left_behind(deployment_run: Any, leftover_processes: Any) -> None:
    res, _, events = deployment_run
    assert events[-1] == "all federation processes stopped"
    assert leftover_processes(str(res.out_dir)) == []


def test_simulation_runtime_gives_the_same_model(
    deployment_run: Any, tmp_path: Path, leftover_processes: Any
) -> None:
    res, rs, _ = deployment_run
    out = tmp_path / "sim"
    # Round 1 also starts the Ray actors (~20 s on a quiet machine, over a minute on a loaded
    # one): longer than this round timeout, which the run's first exchange gets
    # node-wait-timeout on top of. Round 2 is well under a second.
    sim_rs = RunSettings(
        **{**rs.__dict__, "out_dir": str(out), "round_timeout": 10.0, "node_wait_timeout": 240.0}
    )
    _preflown(out, sim_rs)
    sim = train_local(sim_rs, "simulation")
    assert [r["round"] for r in sim.rows] == [1, 2]
    for a, b in zip(res.rows, sim.rows, strict=True):
        assert a["uav_examples"] == b["uav_examples"]
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-5)
        assert a["mae"] == pytest.approx(b["mae"], rel=1e-5)
    _assert_same_models(res.out_dir, sim.out_dir, rounds=2)
    _assert_calibrated(sim.out_dir, sim_rs, [0, 1, 2], [1, 2])
    for a, b in zip(res.rows, sim.rows, strict=True):  # same held-out rows, same model
        assert a["holdout_count"] == b["holdout_count"]
        assert a["holdout_brier"] == pytest.approx(b["holdout_brier"], rel=1e-4)
    assert leftover_processes(str(out)) == []


def test_the_in_process_emulation_is_the_deployment_run(
    deployment_run: Any, tmp_path: Path
) -> None:
    """study.emulate.federated (the ServerApp's FedAvg without Flower, the UAVs' own seeds) gives
    the deployment run's losses, MAE and weights: so a test may use it as the uninterrupted run
    to compare with (tests/server/test_resume.py) instead of training one more federation."""
    res, rs, _ = deployment_run
    _preflown(tmp_path, rs)  # the UAVs' data folders as the run found them
    scn = load_scenario(rs.scenario or None)
    ev = Evaluator(scn, rs.eval_grid, rs.eval_draws)
    maes: list[float] = []
    tr = emulate.federated(
        scn,
        rs,
        tmp_path / "uavs",
        on_weights=lambda _r, spec, w: maes.append(ev.errors(spec, w)["mae"]),
    )
    assert tr.losses == pytest.approx([r["train_loss"] for r in res.rows], rel=1e-5)
    assert maes == pytest.approx([r["mae"] for r in res.rows], rel=1e-5)
    ref = _weights(res.out_dir / "global_model.safetensors")
    assert ref.keys() == tr.weights.keys()
    for k in ref:
        np.testing.assert_allclose(tr.weights[k], ref[k], **SAME_MODEL, err_msg=k)


def test_flower_superexec_gives_the_same_model(
    deployment_run: Any, tmp_path: Path, leftover_processes: Any
) -> None:
    """Flower's own SuperExec (a process per message), each UAV a new interpreter (no zygote),
    and the default layout (warm executor, UAVs forked from the zygote) agree."""
    res, rs, _ = deployment_run
    out = tmp_path / "flower"
    cold_rs = RunSettings(**{**rs.__dict__, "out_dir": str(out)})
    _preflown(out, cold_rs)
    cold = train_local(cold_rs, "deployment", executor="flower", zygote=False)
    assert not (out / "logs" / "zygote.log").exists()
    for a, b in zip(res.rows, cold.rows, strict=True):
        assert a["uav_examples"] == b["uav_examples"]
        # the same updates; FedAvg sums them in arrival order, so equal up to float rounding
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-6)
        assert a["mae"] == pytest.approx(b["mae"], rel=1e-6)
    _assert_same_models(res.out_dir, cold.out_dir, rounds=2)
    warm_pids = {int(t) for row in res.rows for t in row["clientapp_pids"]}
    cold_pids = [int(t) for row in cold.rows for t in row["clientapp_pids"]]
    assert len(warm_pids) == 3  # one executor per UAV served every round
    assert len(set(cold_pids)) == len(cold_pids) == 6  # a new process per message
    assert leftover_processes(str(out)) == []


def test_a_uav_whose_executor_dies_leaves_and_the_run_goes_on(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "exec-lost"
    # 8 rounds: the kill comes once round 1's row is written, which (held-out sums riding in
    # round 2's train messages) is after round 2; on a busy CI machine (three test workers and
    # the container build) it landed after round 4 of a 4-round run, as in the test below
    rs = _fault_settings(out, uavs=3, rounds=8, min_uavs=2, timeout=15.0)
    feds: list[LocalFederation] = []
    killed: list[int] = []

    def kill_executor_of_uav_1(row: dict[str, Any]) -> None:
        if row["round"] == 1:
            node = next(p for p in feds[0].uav_procs() if p.uav_id == 1)
            # the zygote forked it (its parent, not the node's): the node's log names its PID
            said = (out / "logs" / "uav-01.log").read_text()
            pid = int(re.findall(r"ClientApp executor started: pid (\d+)", said)[-1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            node.popen.wait(timeout=30)  # the node notices and ends itself

    res = train_local(rs, on_round=kill_executor_of_uav_1, on_started=feds.append)
    assert len(killed) == 1
    answered = [r["uavs_answered"] for r in res.rows]
    # all three until the kill, then the other two to the end (no round lost, none stalled)
    assert answered[0] == 3 and answered[-1] == 2 and answered == sorted(answered, reverse=True)
    assert set(answered) == {3, 2} and res.lost_uavs == [1]
    node_log = (out / "logs" / "uav-01.log").read_text()
    assert "the ClientApp executor exited with code -9" in node_log
    assert leftover_processes(str(out)) == []


def test_a_lost_uav_does_not_sink_the_run(tmp_path: Path, leftover_processes: Any) -> None:
    out = tmp_path / "lost"
    # 8 rounds: the kill comes from round 1's row, which (held-out sums riding in round 2's
    # train messages) is written only after round 2; on a busy CI machine (three test workers)
    # it landed after round 4 of a 4-round run
    rs = _fault_settings(out, uavs=3, rounds=8, min_uavs=2, timeout=15.0)
    events: list[str] = []
    feds: list[LocalFederation] = []

    def kill_uav_2(row: dict[str, Any]) -> None:
        if row["round"] == 1:
            victim = next(p for p in feds[0].uav_procs() if p.uav_id == 2)
            os.killpg(victim.popen.pid, signal.SIGKILL)

    res = train_local(rs, on_round=kill_uav_2, on_event=events.append, on_started=feds.append)
    assert [r["round"] for r in res.rows] == list(range(1, 9))
    assert res.rows[0]["uavs_answered"] == 3
    assert res.rows[-1]["uavs_answered"] == 2 and res.rows[-1]["lost_uavs"] == [2]
    assert res.lost_uavs == [2]
    # its evaluate went unanswered too: the calibration comes from the two others
    assert res.rows[0]["evaluate_uavs_answered"] == 3
    _assert_calibrated(out, rs, [0, 1], [8])
    assert any("UAV 2 was lost" in e for e in events)
    assert leftover_processes(str(out)) == []


def test_too_few_uavs_fails_clearly_and_keeps_the_last_model(
    tmp_path: Path, leftover_processes: Any
) -> None:
    out = tmp_path / "fail"
    # 8 rounds: the kill comes from the round-1 callback, and on a busy machine (three test
    # workers) rounds 2-3 had ended before it landed; the rounds after the failed one never run
    rs = _fault_settings(out, uavs=2, rounds=8, min_uavs=2, timeout=10.0)
    feds: list[LocalFederation] = []

    def kill_all(row: dict[str, Any]) -> None:
        if row["round"] == 1:
            for p in feds[0].uav_procs():
                os.killpg(p.popen.pid, signal.SIGKILL)

    rs = replace(rs, holdout_every=0)  # the paper: no held-out data, no calibration
    with pytest.raises(LaunchError, match="min-uavs is 2") as err:
        train_local(rs, on_round=kill_all, on_started=feds.append)
    # the kill lands after round 1 (or, on a busy machine, a round or two later): the failed
    # round names the round whose model is kept, and the file holds exactly that round
    failed = int(re.search(r"round (\d+): ", str(err.value)).group(1))  # type: ignore[union-attr]
    _, meta = load_model(out / "global_model.safetensors")
    assert 2 <= failed <= 8 and meta.round == failed - 1
    assert f"the model of round {failed - 1} is kept" in str(err.value)
    assert meta.calibration is None
    assert not (out / "uavs" / "uav-00" / "holdout").exists()
    assert "holdout_count" not in read_metrics(out)[0]
    assert leftover_processes(str(out)) == []


def test_port_taken_is_a_clear_error(tmp_path: Path, leftover_processes: Any) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rs = RunSettings(num_uavs=1, num_server_rounds=1, out_dir=str(tmp_path / "p"), **SMALL)
        with pytest.raises(LaunchError, match=f"port {port} on 127.0.0.1 is taken"):
            train_local(rs, superlink_port=port)
    assert leftover_processes(str(tmp_path / "p")) == []


def test_cli_train_end_to_end(tmp_path: Path, leftover_processes: Any) -> None:
    out = tmp_path / "cli"
    cmd = [
        sys.executable,
        "-m",
        "uavfl",
        "train",
        "--uavs",
        "2",
        "--rounds",
        "1",
        "--local-steps",
        "2",
        "--measurements",
        "100",
        "--eval-grid",
        "10",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "done 1 rounds" in proc.stderr and "MAE" in proc.stderr
    assert (out / "logs" / "zygote.log").is_file()  # by default the UAVs are forked from it
    assert (out / "global_model.safetensors").is_file()
    assert (out / "reliability.png").stat().st_size > 10_000  # the diagram of the last round
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already holds a training run" in again.stderr
    assert leftover_processes(str(out)) == []
