"""Service settings from the environment (UAVFL_ prefix) or the `uavfl serve` flags."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

LOOPBACK = ("127.0.0.1", "localhost", "::1")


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
    workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="server processes; each follows the model folder and swaps models itself",
    )
    default_budget_s: float = Field(default=2.0, gt=0)
    max_budget_s: float = Field(default=10.0, gt=0)
    max_batch: int = Field(default=10_000, ge=1, le=1_000_000)
    max_body_bytes: int = Field(
        default=1_048_576,
        ge=1024,
        le=1 << 30,
        description="largest request body in bytes (413 above it)",
    )
    max_map_points: int = Field(
        default=40_000,
        ge=1,
        description="most grid points per GET /map (each one a model evaluation; 40,000 = a 50 m "
        "grid over 10 km)",
    )
    raster_m: float = Field(default=10.0, gt=0, description="raster cell size the search runs on")
    poll_s: float = Field(default=2.0, gt=0, description="how often the model file is checked")
    torch_threads: int = Field(
        default=1,
        ge=1,
        le=64,
        description="torch threads per process; 1 keeps small per-request batches fast under load",
    )
    raster_threads: int = Field(
        default=0,
        ge=0,
        le=64,
        description="torch threads for building a model's raster; 0 = as many as the cores other "
        "processes leave idle, re-decided every 0.25 s (one beside a busy machine)",
    )
    bound_planners: int = Field(
        default=4,
        ge=1,
        le=64,
        description="planners on the calibrated bound kept per model, one per confidence asked "
        "recently (LRU; ~40 MB each on the 10 m raster); the default confidence's is built at load",
    )
    warm_up: bool = Field(default=True, description="compile the planner kernels before serving")
    cache: str = Field(
        default="",
        description="cache folder for compiled kernels (numba/) and model rasters (planner/); "
        "'' = ~/.cache/uavfl, or the temporary folder when that is not writable",
    )
    api_key: str = Field(
        default="",
        description="bearer token every API request must carry ('' = no access control)",
        repr=False,
    )
    api_key_file: str = Field(
        default="", description="file whose first line is the API key (instead of api_key)"
    )
    ssl_certfile: str = Field(default="", description="PEM certificate: serve HTTPS")
    ssl_keyfile: str = Field(default="", description="PEM private key of ssl_certfile")

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.default_budget_s > self.max_budget_s:
            raise ValueError(
                f"default_budget_s ({self.default_budget_s}) exceeds "
                f"max_budget_s ({self.max_budget_s})"
            )
        if self.api_key and self.api_key_file:
            raise ValueError("give api_key or api_key_file, not both")
        if bool(self.ssl_certfile) != bool(self.ssl_keyfile):
            raise ValueError("TLS needs both ssl_certfile and ssl_keyfile")
        for name in ("ssl_certfile", "ssl_keyfile", "api_key_file"):
            f = getattr(self, name)
            if f and not Path(f).is_file():
                raise ValueError(f"{name}: no file at {f}")
        if self.api_key_file and not self.resolved_api_key():
            raise ValueError(f"api_key_file: {self.api_key_file} holds no key")
        return self

    def resolved_api_key(self) -> str:
        """The key requests must present ('' = none), from api_key or the first line of the file."""
        if self.api_key_file:
            lines = Path(self.api_key_file).read_text().splitlines()
            return lines[0].strip() if lines else ""
        return self.api_key.strip()

    @property
    def loopback(self) -> bool:
        return self.host in LOOPBACK
