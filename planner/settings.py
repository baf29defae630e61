"""The planning service's settings: one definition for the environment and the command line.

Every field is read from its UAVFL_<NAME> environment variable (pydantic-settings), and
`uavfl serve` makes one flag per field from this model (planner/cli_serve.py): the flag is the
field's name in kebab case unless the field names another (`flag`, kept for the flags users
already know), its help is the field's description, its type and default the field's, its
`metavar` optional. A field with `flag` None has no flag (the API key: a flag's value is
visible to every local user).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from uavfl.common.env import SETTINGS_PREFIX

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=SETTINGS_PREFIX, extra="ignore")

    model: str = Field(
        default="runs/latest",
        description="model file, or training output folder whose global_model.safetensors is "
        "served and followed (the service starts before it exists)",
        json_schema_extra={"metavar": "PATH"},
    )
    scenario: str = Field(
        default="",
        description="scenario name or TOML file: the area, step bound and speed ('' = the "
        "model's own when it is an embedded one, else paper-18)",
        json_schema_extra={"metavar": "NAME|FILE"},
    )
    host: str = Field(
        default="127.0.0.1",
        description="address to bind (anything but loopback: set an API key and TLS)",
        json_schema_extra={"metavar": "ADDRESS"},
    )
    port: int = Field(default=8000, ge=0, le=65535, description="port to listen on")
    workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="server processes (each follows the model and swaps it itself; ~1 per core)",
    )
    default_budget_s: float = Field(
        default=2.0,
        gt=0,
        description="default planning time budget of a request, in seconds",
        json_schema_extra={"flag": "--budget", "metavar": "S"},
    )
    max_budget_s: float = Field(
        default=10.0,
        gt=0,
        description="largest time budget a request may ask for, in seconds",
        json_schema_extra={"flag": "--max-budget", "metavar": "S"},
    )
    max_batch: int = Field(
        default=10_000, ge=1, le=1_000_000, description="most points per POST /outage"
    )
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
    raster_m: float = Field(
        default=10.0, gt=0, description="raster cell size of the search in metres"
    )
    poll_s: float = Field(
        default=2.0,
        gt=0,
        description="seconds between checks for a newer model file",
        json_schema_extra={"flag": "--poll", "metavar": "S"},
    )
    torch_threads: int = Field(
        default=1,
        ge=1,
        le=64,
        description="torch threads per server process for requests (1 keeps small per-request "
        "batches fast under load; a model's raster has its own: --raster-threads)",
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
        json_schema_extra={"metavar": "DIR"},
    )
    api_key: str = Field(
        default="",
        description="bearer token every API request must carry ('' = no access control)",
        repr=False,
        json_schema_extra={"flag": None},
    )
    api_key_file: str = Field(
        default="",
        description="file whose first line is the bearer API key (or the key itself in env "
        "UAVFL_API_KEY)",
        json_schema_extra={"metavar": "FILE"},
    )
    ssl_certfile: str = Field(
        default="",
        description="PEM certificate: serve HTTPS (with --ssl-keyfile)",
        json_schema_extra={"metavar": "FILE"},
    )
    ssl_keyfile: str = Field(
        default="",
        description="PEM private key of --ssl-certfile",
        json_schema_extra={"metavar": "FILE"},
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field(
        default="info", description="log level of the service and uvicorn"
    )

    @field_validator("log_level", mode="before")
    @classmethod
    def _lower(cls, v: object) -> object:
        return v.lower() if isinstance(v, str) else v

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
