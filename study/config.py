"""The study's sizes (`StudyConfig`, validated on construction) and its per-run settings."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from uavfl.common.runconfig import OPTIMIZERS, RunSettings, ray_address_ok

ENGINES = ("simulation", "inprocess")


@dataclass(frozen=True)
class StudyConfig:
    """Every size of the study; `quick_defaults()` is the reduced version the CI test runs."""

    out: Path
    work: Path
    seed: int = 0
    scenario: str = ""
    num_uavs: int = 10
    rounds: int = 40
    local_steps: int = 10
    measurements: int = 500
    # The project's training defaults (Adam + cosine decay); `--optimizer sgd --lr 0.05` is the
    # paper's plain SGD, which needs far more than 40 rounds for a usable map.
    optimizer: str = RunSettings().optimizer
    learning_rate: float = RunSettings().learning_rate
    fl_check: bool = True
    fl_engine: str = "simulation"
    sweep_engine: str = "simulation"
    ray_address: str = ""  # the simulation engine's Ray cluster ('' = each run's own Ray)
    sweep_rounds: int = 20
    h_values: tuple[int, ...] = (1, 5, 10, 20)
    u_values: tuple[int, ...] = (2, 5, 10, 20, 50, 100)
    truth_n: int = 100
    truth_draws: int = 2000
    eval_grid: int = 40
    eval_draws: int = 1000
    raster_m: float = 10.0
    pairs: int = 50
    p0s: tuple[float, ...] = (0.2, 0.3, 0.4)
    margins: tuple[float, ...] = (0.02, 0.05, 0.1)
    # The safety trade-off (issue 12): calibrated bound at these confidences vs the best fixed
    # margin of margin_grid (picked on other pairs, seed + 1) vs no margin, on slack pairs.
    confidences: tuple[float, ...] = (0.9, 0.95, 0.99)
    margin_grid: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15)
    waypoint_draws: int = 2000
    min_pair_m: float = 500.0
    plan_budget_s: float = 2.0
    quick: bool = False
    # both measurement modes on the three shipped worlds (study/skies.py): the skies table
    skies: bool = True
    sky_points: int = 20_000
    sky_pairs: int = 15
    command: str = ""

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)

        need(self.fl_engine in ENGINES, f"--fl-engine must be one of {ENGINES}")
        need(self.sweep_engine in ENGINES, f"--sweep-engine must be one of {ENGINES}")
        need(
            ray_address_ok(self.ray_address),
            f"--ray-address must be '', 'auto' or HOST:PORT, got {self.ray_address!r}",
        )
        need(
            not self.ray_address or "simulation" in (self.fl_engine, self.sweep_engine),
            "--ray-address is for the simulation engine: --fl-engine or --sweep-engine simulation",
        )
        need(self.num_uavs >= 1, "--uavs must be >= 1")
        need(self.rounds >= 1 and self.sweep_rounds >= 1, "--rounds/--sweep-rounds must be >= 1")
        need(self.local_steps >= 1 and self.measurements >= 1, "--local-steps/--measurements >= 1")
        need(self.optimizer in OPTIMIZERS, f"--optimizer must be one of {OPTIMIZERS}")
        need(math.isfinite(self.learning_rate) and self.learning_rate > 0, "--lr must be > 0")
        need(bool(self.h_values) and min(self.h_values) >= 1, "--h-values: integers >= 1")
        need(bool(self.u_values) and min(self.u_values) >= 1, "--u-values: integers >= 1")
        need(self.truth_n >= 10, "--truth-grid must be >= 10")
        need(self.truth_draws >= 100 and self.waypoint_draws >= 100, "draws must be >= 100")
        need(self.pairs >= 1, "--pairs must be >= 1")
        need(all(0 < p < 1 for p in self.p0s), "--p0s must lie in (0, 1)")
        need(all(0 < m < min(self.p0s) for m in self.margins), "--margins in (0, min P0)")
        need(all(0.5 < c < 1 for c in self.confidences), "--confidences must lie in (0.5, 1)")
        need(
            bool(self.margin_grid) and all(0 < m < min(self.p0s) for m in self.margin_grid),
            "--margin-grid in (0, min P0)",
        )
        need(math.isfinite(self.raster_m) and 5 <= self.raster_m <= 200, "--raster in [5, 200] m")
        need(self.plan_budget_s > 0 and self.min_pair_m >= 0, "budget > 0, min pair distance >= 0")

    @classmethod
    def quick_defaults(cls, out: Path, work: Path) -> StudyConfig:
        """A few minutes here: one small Flower run, sweeps in one process, few pairs."""
        return cls(
            out=out,
            work=work,
            num_uavs=4,
            rounds=5,
            local_steps=10,
            measurements=200,
            # Adam: 200 steps give a map with real contrast; SGD at 0.05 stays nearly flat.
            optimizer="adam",
            learning_rate=0.003,
            fl_engine="simulation",
            sweep_engine="inprocess",
            sweep_rounds=3,
            u_values=(2, 5, 10),  # the same code path as the full sweep to 100, shorter
            truth_n=40,
            truth_draws=400,
            eval_grid=10,
            eval_draws=100,
            raster_m=50.0,
            pairs=3,
            margins=(0.05,),
            margin_grid=(0.02, 0.05, 0.1),
            waypoint_draws=300,
            plan_budget_s=1.0,
            quick=True,
            sky_points=3_000,
            sky_pairs=0,
        )


def run_settings(cfg: StudyConfig, uavs: int, steps: int, rounds: int, out: Path) -> RunSettings:
    """The RunSettings of one training run of the study: U UAVs, H local steps, R rounds
    (the Ray address is used by the simulation engine's runs only)."""
    return RunSettings(
        ray_address=cfg.ray_address,
        num_uavs=uavs,
        num_server_rounds=rounds,
        local_steps=steps,
        measurements_per_round=cfg.measurements,
        optimizer=cfg.optimizer,
        learning_rate=cfg.learning_rate,
        seed=cfg.seed,
        scenario=cfg.scenario,
        out_dir=str(out),
        eval_grid=cfg.eval_grid,
        eval_draws=cfg.eval_draws,
    )
