"""A UAV in the RSRP mode: its log, its held-out log, its targets and its evaluate sums."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavfl.client.dataset import row_dtype
from uavfl.client.holdout import HOLDOUT_DIR, committed_holdout_targets, evaluate_holdout
from uavfl.client.uav import UAV
from uavfl.common import rsrp, tail_match
from uavfl.common.calibration import AnchorGrid
from uavfl.common.errors import DataLogError
from uavfl.common.modelspec import ModelSpec
from uavfl.common.scenario import load_scenario

MODEM = rsrp.RsrpSpec()


def test_the_link_bits_and_flight_are_the_link_modes_own(tmp_path: Path) -> None:
    scn = load_scenario("uma-av-18")
    a = UAV(scn, 3, 10, tmp_path / "rsrp", seed=1, modem=MODEM)
    b = UAV(scn, 3, 10, tmp_path / "link", seed=1)
    for _ in range(2):
        a.measure(300, holdout_every=5)
        b.measure(300, holdout_every=5)
    assert np.array_equal(a.log.xy, b.log.xy) and np.array_equal(a.log.labels, b.log.labels)
    # the link log is byte for byte the paper's 12-byte rows; the RSRP one carries the reports
    assert (tmp_path / "link" / "measurements.bin").stat().st_size == 600 * 12
    rows = np.fromfile(tmp_path / "rsrp" / "measurements.bin", row_dtype(MODEM.cells))
    assert len(rows) == 600 and np.all(np.isnan(rows["twin_outage"]))
    assert np.all(np.diff(rows["report_outage"], axis=1) >= -1e-6)  # more tail, more outage


def test_a_reopened_rsrp_uav_goes_on_where_it_stopped(tmp_path: Path) -> None:
    scn = load_scenario("paper-18")
    a = UAV(scn, 0, 4, tmp_path / "u", seed=0, modem=MODEM)
    a.measure(200, server_round=1, holdout_every=4)
    again = UAV(scn, 0, 4, tmp_path / "u", seed=0)  # the log says it is an RSRP log
    assert again.modem == MODEM
    again.measure(200, server_round=2, holdout_every=4)
    ref = UAV(scn, 0, 4, tmp_path / "ref", seed=0, modem=MODEM)
    ref.measure(200, server_round=1, holdout_every=4)
    ref.measure(200, server_round=2, holdout_every=4)
    got = (tmp_path / "u" / "measurements.bin").read_bytes()
    assert got == (tmp_path / "ref" / "measurements.bin").read_bytes()
    assert (tmp_path / "u" / HOLDOUT_DIR / "measurements.bin").read_bytes() == (
        tmp_path / "ref" / HOLDOUT_DIR / "measurements.bin"
    ).read_bytes()


def test_a_log_of_one_mode_refuses_the_other(tmp_path: Path) -> None:
    scn = load_scenario("paper-18")
    u = UAV(scn, 0, 4, tmp_path / "u", seed=0)
    u.measure(50)
    with pytest.raises(DataLogError, match="empty --data-dir"):
        u.use_modem(MODEM)


def test_held_out_places_lie_between_training_places_with_two_reports(tmp_path: Path) -> None:
    scn = load_scenario("city-18")
    u = UAV(scn, 1, 10, tmp_path / "u", seed=0, modem=MODEM)
    u.measure(400, server_round=1, holdout_every=5)
    xy, _labels, t, w, noise, match_var = committed_holdout_targets(
        scn.width_m, scn.length_m, tmp_path / "u", 1, MODEM
    )
    train = u.log.xy.astype(np.float64)
    assert len(xy) == 80
    d = np.min(np.linalg.norm(xy[:, None] - train[None], axis=-1), axis=1)
    assert np.all(d > 1.0) and np.all(d <= scn.step_m / 2 + 1e-3)  # half-way along a leg
    assert np.all((t >= 0) & (t <= 1)) and abs(float(w.mean()) - 1.0) < 1e-9
    # two independent reports: their half-difference is noise of the modem's size, not zero
    assert 0.002 < float(np.std(noise)) < 0.2
    # the tail match's own variance: positive where there are bits, at most an outage's
    assert np.all((match_var > 0) & (match_var <= tail_match.MAX_MATCH_VAR))


def test_the_evaluate_step_sends_conformal_sums_only_in_the_rsrp_mode(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from uavfl.client.trainer import Trainer
    from uavfl.common.model import build_model, get_weights

    scn = load_scenario("paper-18")
    grid = AnchorGrid(scn.width_m, scn.length_m, 500.0)
    trainer = Trainer()
    for spec, mode in ((ModelSpec(measurement="rsrp"), MODEM), (ModelSpec(), None)):
        folder = tmp_path / f"u-{spec.measurement}"
        u = UAV(scn, 0, 4, folder, seed=0, modem=mode)
        u.measure(300, server_round=1, holdout_every=3)
        w = get_weights(build_model(spec))
        header, sums = evaluate_holdout(trainer, spec, w, folder, 1, grid, 250.0)
        assert header["count"] == 100
        assert ("conformal" in sums) == (mode is not None)
        if mode is not None:
            assert float(sums["conformal"]["counts"].sum()) == pytest.approx(100.0)
            assert float(sums["conformal"]["support"].sum()) == 100.0


def test_a_rician_world_keeps_link_mode_held_out_bits_and_refuses_the_rsrp_mode(
    tmp_path: Path,
) -> None:
    import subprocess
    import sys
    from dataclasses import replace

    pytest.importorskip("torch")
    from uavfl.client.trainer import Trainer
    from uavfl.common.model import build_model, get_weights
    from uavfl.common.runconfig import RoundConfig, RunSettings

    scn = replace(load_scenario("uma-av-18"), fading="rician")
    rs = RunSettings(local_steps=1, measurements_per_round=100, holdout_every=5)
    rc = RoundConfig.build(rs, scn.width_m, scn.length_m, 1)
    assert rc.spec.holdout_report == "rsrp"  # the default asks for RSRP held-out reports
    u = UAV(scn, 0, 10, tmp_path / "u", seed=0)
    w = get_weights(build_model(rc.spec))
    u.train_round(rc.spec, w, rc.train, 100, 1, 5)  # no closed form: held-out bits only
    assert u.holdout_modem is None and len(u.holdout.log) == 20
    header, sums = evaluate_holdout(
        Trainer(),
        rc.spec,
        w,
        tmp_path / "u",
        1,
        AnchorGrid(scn.width_m, scn.length_m, 500.0),
        250.0,
    )
    assert header["count"] == 20 and "conformal" not in sums  # the kernel bound's sums
    # the RSRP mode itself says at once that it cannot run there
    toml = tmp_path / "rician.toml"
    text = (Path(__file__).parents[2] / "common" / "scenarios" / "uma_av18.toml").read_text()
    toml.write_text(text.replace('model = "uma-av"', 'model = "uma-av"\nfading = "rician"'))
    cmd = [sys.executable, "-m", "uavfl", "train", "--measurement", "rsrp", "--scenario"]
    cmd += [str(toml), "--rounds", "1", "--out", str(tmp_path / "out")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Rayleigh fading only" in proc.stderr, proc.stderr
