"""Service settings from the environment (UAVFL_ prefix) or the `uavfl serve` flags."""

from __future__ import annotations

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="UAVFL_", extra="ignore")

    model: str = Field(
        default="runs/latest",
        description="a model file, or a training output folder whose global_model.safetensors is "
        "served and followed",
    )
    scenario: str = Field(
        default="",
        description="scenario name or TOML file: the area, step bound and speed ('' = paper-18)",
    )
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    default_budget_s: float = Field(default=2.0, gt=0)
    max_budget_s: float = Field(default=10.0, gt=0)
    max_batch: int = Field(default=10_000, ge=1, le=1_000_000)
    max_map_points: int = Field(default=250_000, ge=1)
    raster_m: float = Field(default=10.0, gt=0, description="raster cell size the search runs on")
    poll_s: float = Field(default=2.0, gt=0, description="how often the model file is checked")
    torch_threads: int = Field(
        default=1,
        ge=1,
        le=64,
        description="torch threads per process; 1 keeps small per-request batches fast under load",
    )
    warm_up: bool = Field(default=True, description="compile the planner kernels before serving")

    @model_validator(mode="after")
    def _budgets(self) -> Settings:
        if self.default_budget_s > self.max_budget_s:
            raise ValueError(
                f"default_budget_s ({self.default_budget_s}) exceeds "
                f"max_budget_s ({self.max_budget_s})"
            )
        return self
