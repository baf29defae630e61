"""The common yardstick of Figs. 3/4 and the fair baselines' step counts and selection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavfl.common.errors import DataLogError
from uavfl.common.runconfig import RunSettings
from uavfl.common.scenario import load_scenario
from uavfl.common.truth import truth_grid
from uavfl.study import emulate
from uavfl.study.yardstick import Yardstick, score_round_files


def _rs(**kw: object) -> RunSettings:
    base: dict[str, object] = dict(
        num_uavs=2, num_server_rounds=3, local_steps=4, measurements_per_round=200
    )
    base.update(kw)
    return RunSettings(**base)  # type: ignore[arg-type]


def test_yardstick_scores_every_round_on_one_grid_and_respects_the_floor(tmp_path: Path) -> None:
    scn = load_scenario(None)
    ys = Yardstick.from_truth(truth_grid(scn, n=12, draws=200))
    seen: list[tuple[int, float, float]] = []
    tr = emulate.federated(
        scn,
        _rs(),
        tmp_path / "fl",
        on_weights=lambda r, spec, w: seen.append((r, *ys.score(spec, w))),
    )
    assert [r for r, _, _ in seen] == [1, 2, 3]
    assert tr.steps == 2 * 3 * 4 and len(tr.round_s) == 3 and min(tr.round_s) > 0
    # Gibbs' inequality: cross-entropy against the truth >= the truth's own entropy
    assert all(ce >= ys.entropy - 1e-9 and 0 < mae < 1 for _, ce, mae in seen)
    # the last round's score is the final model's
    assert seen[-1][1:] == ys.score(tr.spec, tr.weights)
    # a model that predicts the truth exactly scores the floor (the floor is right)
    t = np.clip(ys.outage, 1e-7, 1 - 1e-7)
    assert ys.entropy == pytest.approx(float(np.mean(-(t * np.log(t) + (1 - t) * np.log1p(-t)))))


def test_round_files_missing_is_an_error(tmp_path: Path) -> None:
    scn = load_scenario(None)
    ys = Yardstick.from_truth(truth_grid(scn, n=10, draws=100))
    with pytest.raises(DataLogError, match="round 1"):
        score_round_files(ys, tmp_path, 2)


def test_centralised_takes_the_steps_it_is_given(tmp_path: Path) -> None:
    scn = load_scenario(None)
    rs = _rs()
    default = emulate.centralised(scn, rs, tmp_path / "a")
    assert default.steps == 3 * 4  # R x H
    equal = emulate.centralised(scn, rs, tmp_path / "b", steps_per_round=2 * 4)
    assert equal.steps == 2 * 3 * 4  # U x R x H
    timed = emulate.centralised(scn, rs, tmp_path / "c", seconds_per_round=[0.5, 0.5, 0.5])
    assert timed.steps >= 3 and len(timed.round_s) == 3


def test_local_only_keeps_held_out_logs_to_pick_without_the_truth(tmp_path: Path) -> None:
    scn = load_scenario(None)
    rs = _rs(holdout_every=5)
    locs = emulate.local_only(scn, rs, tmp_path / "loc")
    dirs = emulate.uav_dirs(tmp_path / "loc", 2)
    own = [emulate.holdout_log_loss(t.spec, t.weights, d) for t, d in zip(locs, dirs, strict=True)]
    assert all(np.isfinite(own)) and all(0 < x < 5 for x in own)
    # with no held-out logs there is nothing to pick by: NaN, not a made-up number
    off = emulate.local_only(scn, _rs(holdout_every=0), tmp_path / "off")
    d0 = emulate.uav_dirs(tmp_path / "off", 2)[0]
    assert np.isnan(emulate.holdout_log_loss(off[0].spec, off[0].weights, d0))
