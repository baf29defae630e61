"""The run configuration (Flower run config keys) and the per-round config sent to UAVs."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from importlib import resources
from typing import Any

from uavfl.common.errors import ConfigError
from uavfl.common.modelspec import ENCODINGS, MEASUREMENTS, ModelSpec
from uavfl.common.options import coerce

LR_SCHEDULES = ("constant", "cosine")
OPTIMIZERS = ("sgd", "momentum", "adam")
# The ServerApp's aggregation: Flower's FedAvg, or its server-side optimisers on FedAvg's
# m_u-weighted mean (flwr.serverapp.strategy.FedAdam / FedYogi, server learning rate server-lr).
STRATEGIES = ("fedavg", "fedadam", "fedyogi")


def ray_address_ok(address: str) -> bool:
    """'' (a Ray instance of the run's own), 'auto' (Ray's own lookup) or HOST:PORT."""
    if address in ("", "auto"):
        return True
    host, sep, port = address.rpartition(":")
    return bool(sep and host and "/" not in host and port.isdigit() and 0 < int(port) < 65536)


def app_config_defaults() -> dict[str, Any]:
    """The one table of run-config defaults: `[tool.flwr.app.config]` of uavfl's pyproject.toml.

    The package ships the project's pyproject.toml as `uavfl/common/project.toml` (a symlink
    in the checkout, a copy in a wheel), so an installed uavfl reads the same table that
    `flwr run` reads; nothing is copied into code.
    """
    text = resources.files("uavfl.common").joinpath("project.toml").read_text()
    return dict(tomllib.loads(text)["tool"]["flwr"]["app"]["config"])


_D = app_config_defaults()

# Keys that say where a run writes or computes, not what it computes: `--resume` may change them.
PLACEMENT_KEYS = ("out-dir", "ray-address")


@dataclass(frozen=True)
class TrainConfig:
    """Per-round local training settings (sent by the server each round)."""

    local_steps: int = _D["local-steps"]
    batch_size: int = _D["batch-size"]
    learning_rate: float = _D["learning-rate"]
    optimizer: str = _D["optimizer"]
    momentum: float = _D["momentum"]

    def __post_init__(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.local_steps < 1 or self.batch_size < 1 or not self.learning_rate > 0:
            raise ConfigError("local_steps, batch_size and learning_rate must be positive")


@dataclass(frozen=True)
class RunSettings:
    """Every key of [tool.flwr.app.config]; dashes in the TOML, underscores here.

    Defaults are read from that table (`app_config_defaults`); a key added there without a
    field here (or the reverse) fails at import.
    """

    num_uavs: int = _D["num-uavs"]
    num_server_rounds: int = _D["num-server-rounds"]
    min_uavs: int = _D["min-uavs"]
    fraction_train: float = _D["fraction-train"]
    local_steps: int = _D["local-steps"]
    batch_size: int = _D["batch-size"]
    learning_rate: float = _D["learning-rate"]
    lr_schedule: str = _D["lr-schedule"]
    lr_final: float = _D["lr-final"]
    optimizer: str = _D["optimizer"]
    momentum: float = _D["momentum"]
    strategy: str = _D["strategy"]
    server_lr: float = _D["server-lr"]
    encoding: str = _D["encoding"]
    fourier_features: int = _D["fourier-features"]
    fourier_scale: float = _D["fourier-scale"]
    measurements_per_round: int = _D["measurements-per-round"]
    measurement: str = _D["measurement"]
    rsrp_cells: int = _D["rsrp-cells"]
    rsrp_error_db: float = _D["rsrp-error-db"]
    rsrp_bias_db: float = _D["rsrp-bias-db"]
    rsrp_floor_dbm: float = _D["rsrp-floor-dbm"]
    holdout_report: str = _D["holdout-report"]
    rsrp_fourier_features: int = _D["rsrp-fourier-features"]
    rsrp_fourier_scale: float = _D["rsrp-fourier-scale"]
    seed: int = _D["seed"]
    scenario: str = _D["scenario"]
    out_dir: str = _D["out-dir"]
    save_every: int = _D["save-every"]
    eval_grid: int = _D["eval-grid"]
    eval_draws: int = _D["eval-draws"]
    round_timeout: float = _D["round-timeout"]
    node_wait_timeout: float = _D["node-wait-timeout"]
    holdout_every: int = _D["holdout-every"]
    calibrate_every: int = _D["calibrate-every"]
    calibration_cell: float = _D["calibration-cell"]
    calibration_bandwidth: float = _D["calibration-bandwidth"]
    ray_address: str = _D["ray-address"]

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ConfigError(msg)

        need(self.num_uavs >= 1, "num-uavs must be >= 1")
        need(self.num_server_rounds >= 1, "num-server-rounds must be >= 1")
        need(1 <= self.min_uavs <= self.num_uavs, "min-uavs must be in [1, num-uavs]")
        need(0 < self.fraction_train <= 1, "fraction-train must be in (0, 1]")
        need(self.local_steps >= 1, "local-steps must be >= 1")
        need(self.batch_size >= 1, "batch-size must be >= 1")
        need(math.isfinite(self.learning_rate) and self.learning_rate > 0, "learning-rate > 0")
        need(self.lr_schedule in LR_SCHEDULES, f"lr-schedule must be one of {LR_SCHEDULES}")
        need(self.lr_final > 0, "lr-final must be > 0")
        need(self.optimizer in OPTIMIZERS, f"optimizer must be one of {OPTIMIZERS}")
        need(self.strategy in STRATEGIES, f"strategy must be one of {STRATEGIES}")
        need(math.isfinite(self.server_lr) and self.server_lr > 0, "server-lr must be > 0")
        need(self.encoding in ENCODINGS, f"encoding must be one of {ENCODINGS}")
        need(self.measurements_per_round >= 1, "measurements-per-round must be >= 1")
        need(self.measurement in MEASUREMENTS, f"measurement must be one of {MEASUREMENTS}")
        need(self.holdout_report in MEASUREMENTS, f"holdout-report must be one of {MEASUREMENTS}")
        need(1 <= self.rsrp_cells <= 64, "rsrp-cells must be in [1, 64]")
        need(1 <= self.rsrp_fourier_features <= 4096, "rsrp-fourier-features in [1, 4096]")
        need(
            math.isfinite(self.rsrp_fourier_scale) and self.rsrp_fourier_scale > 0,
            "rsrp-fourier-scale must be > 0",
        )
        need(
            all(math.isfinite(v) and 0 <= v <= 20 for v in (self.rsrp_error_db, self.rsrp_bias_db)),
            "rsrp-error-db and rsrp-bias-db must be in [0, 20] dB",
        )
        need(
            math.isfinite(self.rsrp_floor_dbm) and -200 <= self.rsrp_floor_dbm <= 0,
            "rsrp-floor-dbm must be in [-200, 0] dBm",
        )
        need(self.save_every >= 1, "save-every must be >= 1")
        need(self.eval_grid >= 2 and self.eval_draws >= 10, "eval-grid >= 2, eval-draws >= 10")
        need(self.round_timeout > 0 and self.node_wait_timeout > 0, "timeouts must be > 0")
        need(self.holdout_every >= 0, "holdout-every must be >= 0 (0: no held-out data)")
        need(self.calibrate_every >= 0, "calibrate-every must be >= 0 (0: the last round only)")
        need(
            math.isfinite(self.calibration_cell) and self.calibration_cell > 0,
            "calibration-cell must be > 0",
        )
        need(
            math.isfinite(self.calibration_bandwidth) and self.calibration_bandwidth > 0,
            "calibration-bandwidth must be > 0",
        )
        need(
            ray_address_ok(self.ray_address),
            f"ray-address must be '', 'auto' or HOST:PORT (a Ray head's GCS address), "
            f"got {self.ray_address!r}",
        )

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> RunSettings:
        """From a Flower run config (dashed keys); unknown keys and wrong types are errors."""
        known = {f.name for f in fields(cls)}
        defaults = cls()
        kwargs: dict[str, Any] = {}
        for key, value in cfg.items():
            name = key.replace("-", "_")
            if name not in known:
                raise ConfigError(f"unknown run-config key {key!r}")
            kwargs[name] = coerce(key, value, getattr(defaults, name))
        return cls(**kwargs)

    def to_run_config(self) -> dict[str, Any]:
        return {k.replace("_", "-"): v for k, v in asdict(self).items()}

    def run_limit_s(self) -> float:
        """How long a whole run may take before its launcher gives up on it: the wait for the
        UAVs, the first round's start-up allowance (node-wait-timeout again, server/app.py),
        every round's timeout, and 120 s for start and stop."""
        return 2 * self.node_wait_timeout + 120.0 + self.num_server_rounds * self.round_timeout

    def calibrates(self, server_round: int) -> bool:
        """Whether round `server_round`'s model gets the UAVs' held-out sums (its calibration):
        with held-out data, every calibrate-every-th round's and always the last one's."""
        if self.holdout_every == 0:
            return False
        every = self.calibrate_every
        return server_round == self.num_server_rounds or (every > 0 and server_round % every == 0)

    def learning_rate_at(self, server_round: int) -> float:
        """Learning rate for a round (1-based): constant, or cosine from lr to lr-final."""
        if self.lr_schedule == "constant" or self.num_server_rounds == 1:
            return self.learning_rate
        t = (server_round - 1) / (self.num_server_rounds - 1)
        return self.lr_final + 0.5 * (self.learning_rate - self.lr_final) * (
            1 + math.cos(math.pi * t)
        )


@dataclass(frozen=True)
class RoundConfig:
    """What a UAV needs for one round: model spec, local training, new measurements.

    `holdout_every` = k: every k-th new measurement position is also reported a second time
    into the UAV's held-out log (client/holdout.py); 0: none.
    """

    spec: ModelSpec
    train: TrainConfig
    measurements_per_round: int
    holdout_every: int = 0

    @classmethod
    def build(
        cls, rs: RunSettings, width_m: float, length_m: float, server_round: int
    ) -> RoundConfig:
        rsrp = rs.measurement == "rsrp"  # its targets carry far less noise: a finer encoding
        spec = ModelSpec(
            width_m=width_m,
            length_m=length_m,
            encoding=rs.encoding,
            fourier_features=rs.rsrp_fourier_features if rsrp else rs.fourier_features,
            fourier_scale=rs.rsrp_fourier_scale if rsrp else rs.fourier_scale,
            encoding_seed=rs.seed,
            measurement=rs.measurement,
            rsrp_cells=rs.rsrp_cells,
            rsrp_error_db=rs.rsrp_error_db,
            rsrp_bias_db=rs.rsrp_bias_db,
            rsrp_floor_dbm=rs.rsrp_floor_dbm,
            holdout_report=rs.holdout_report if rs.holdout_every > 0 else "link",
        )
        train = TrainConfig(
            local_steps=rs.local_steps,
            batch_size=rs.batch_size,
            learning_rate=rs.learning_rate_at(server_round),
            optimizer=rs.optimizer,
            momentum=rs.momentum,
        )
        return cls(spec, train, rs.measurements_per_round, rs.holdout_every)

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {f"spec.{k}": v for k, v in self.spec.to_dict().items()}
        out.update({f"train.{k}": v for k, v in asdict(self.train).items()})
        out["measurements-per-round"] = self.measurements_per_round
        out["holdout-every"] = self.holdout_every
        return out

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> RoundConfig:
        spec_kw = {k[5:]: v for k, v in cfg.items() if k.startswith("spec.")}
        train_kw = {k[6:]: v for k, v in cfg.items() if k.startswith("train.")}
        return cls(
            ModelSpec(**spec_kw),
            TrainConfig(**train_kw),
            int(cfg["measurements-per-round"]),
            int(cfg.get("holdout-every", 0)),  # a server without held-out data sends none
        )


def _check_table() -> None:
    """The dataclass and the pyproject table name the same keys (a drift fails at import)."""
    names = {f.name.replace("_", "-") for f in fields(RunSettings)}
    if names != set(_D):
        raise ConfigError(
            f"[tool.flwr.app.config] and RunSettings disagree: {sorted(names ^ set(_D))}"
        )


_check_table()
