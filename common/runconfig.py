"""The run configuration (Flower run config keys) and the per-round config sent to UAVs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from uavfl.common.model import ENCODINGS, ModelSpec

LR_SCHEDULES = ("constant", "cosine")
OPTIMIZERS = ("sgd", "momentum", "adam")


@dataclass(frozen=True)
class TrainConfig:
    """Per-round local training settings (sent by the server each round)."""

    local_steps: int = 10
    batch_size: int = 500
    learning_rate: float = 0.05
    optimizer: str = "sgd"
    momentum: float = 0.9

    def __post_init__(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.local_steps < 1 or self.batch_size < 1 or not self.learning_rate > 0:
            raise ValueError("local_steps, batch_size and learning_rate must be positive")


@dataclass(frozen=True)
class RunSettings:
    """Every key of [tool.flwr.app.config]; dashes in the TOML, underscores here."""

    num_uavs: int = 10
    num_server_rounds: int = 3
    min_uavs: int = 1
    local_steps: int = 10
    batch_size: int = 500
    learning_rate: float = 0.003
    lr_schedule: str = "cosine"
    lr_final: float = 0.0003
    optimizer: str = "adam"
    momentum: float = 0.9
    encoding: str = "fourier"
    fourier_features: int = 64
    fourier_scale: float = 1.5
    measurements_per_round: int = 500
    seed: int = 0
    scenario: str = ""
    out_dir: str = "runs/latest"
    save_every: int = 1
    eval_grid: int = 40
    eval_draws: int = 1000
    round_timeout: float = 120.0
    node_wait_timeout: float = 120.0

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)

        need(self.num_uavs >= 1, "num-uavs must be >= 1")
        need(self.num_server_rounds >= 1, "num-server-rounds must be >= 1")
        need(1 <= self.min_uavs <= self.num_uavs, "min-uavs must be in [1, num-uavs]")
        need(self.local_steps >= 1, "local-steps must be >= 1")
        need(self.batch_size >= 1, "batch-size must be >= 1")
        need(math.isfinite(self.learning_rate) and self.learning_rate > 0, "learning-rate > 0")
        need(self.lr_schedule in LR_SCHEDULES, f"lr-schedule must be one of {LR_SCHEDULES}")
        need(self.lr_final > 0, "lr-final must be > 0")
        need(self.optimizer in OPTIMIZERS, f"optimizer must be one of {OPTIMIZERS}")
        need(self.encoding in ENCODINGS, f"encoding must be one of {ENCODINGS}")
        need(self.measurements_per_round >= 1, "measurements-per-round must be >= 1")
        need(self.save_every >= 1, "save-every must be >= 1")
        need(self.eval_grid >= 2 and self.eval_draws >= 10, "eval-grid >= 2, eval-draws >= 10")
        need(self.round_timeout > 0 and self.node_wait_timeout > 0, "timeouts must be > 0")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> RunSettings:
        """From a Flower run config (dashed keys); unknown keys are an error."""
        known = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in cfg.items():
            name = key.replace("-", "_")
            if name not in known:
                raise ValueError(f"unknown run-config key {key!r}")
            typ = type(getattr(cls(), name))
            kwargs[name] = typ(value)
        return cls(**kwargs)

    def to_run_config(self) -> dict[str, Any]:
        return {k.replace("_", "-"): v for k, v in asdict(self).items()}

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
    """What a UAV needs for one round: model spec, local training, new measurements."""

    spec: ModelSpec
    train: TrainConfig
    measurements_per_round: int

    @classmethod
    def build(
        cls, rs: RunSettings, width_m: float, length_m: float, server_round: int
    ) -> RoundConfig:
        spec = ModelSpec(
            width_m=width_m,
            length_m=length_m,
            encoding=rs.encoding,
            fourier_features=rs.fourier_features,
            fourier_scale=rs.fourier_scale,
            encoding_seed=rs.seed,
        )
        train = TrainConfig(
            local_steps=rs.local_steps,
            batch_size=rs.batch_size,
            learning_rate=rs.learning_rate_at(server_round),
            optimizer=rs.optimizer,
            momentum=rs.momentum,
        )
        return cls(spec, train, rs.measurements_per_round)

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {f"spec.{k}": v for k, v in self.spec.to_dict().items()}
        out.update({f"train.{k}": v for k, v in asdict(self.train).items()})
        out["measurements-per-round"] = self.measurements_per_round
        return out

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> RoundConfig:
        spec_kw = {k[5:]: v for k, v in cfg.items() if k.startswith("spec.")}
        train_kw = {k[6:]: v for k, v in cfg.items() if k.startswith("train.")}
        return cls(
            ModelSpec(**spec_kw), TrainConfig(**train_kw), int(cfg["measurements-per-round"])
        )
