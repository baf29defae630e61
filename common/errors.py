"""The one exception tree of uavfl: every failure a user can act on is a `UavflError`.

    UavflError                    root; str() is one line that says what to do next
    ├── ConfigError               a bad flag, run-config key, TOML file or setting
    │   └── ScenarioError         a scenario file that cannot be used (names the key)
    ├── ModelFileError            a model file that is missing, corrupt, foreign or non-finite
    ├── DataError                 a UAV's own data
    │   ├── DataLogError          its measurement log on disk
    │   └── WireError             the ClientApp <-> UAV worker socket
    ├── PackingError              weights that do not match the model's flat layout
    ├── FederationError           the Flower side
    │   ├── LaunchError           a local federation process failed to start or died
    │   ├── FlowerCommandError    the `flwr` CLI failed (e.g. the SuperLink is unreachable)
    │   ├── UnsupportedFlowerError  not a Flower release uavfl was tested on (flower_compat)
    │   └── RoundFailed           a round got too few answers (the last model is kept)
    ├── PlanFailure               no path for this request (reason + least feasible P0)
    └── ModelUnavailable          the planning service has no model to serve yet

Classes that were ValueError / RuntimeError before keep that base too, so callers that catch
the builtin still work. `detail` holds what does not fit on one line (a log tail); the CLI
prints it only with `uavfl --debug`.
"""

from __future__ import annotations


class UavflError(Exception):
    """Root of every uavfl error; the message is one line that says what to do next."""

    exit_code = 2

    def __init__(self, message: str, *, detail: str = "") -> None:
        super().__init__(message)
        self.detail = detail


class ConfigError(UavflError, ValueError):
    """A bad flag, run-config key, TOML file or setting."""


class ScenarioError(ConfigError):
    """A scenario file that cannot be used; the message names the key."""


class ModelFileError(UavflError, ValueError):
    """A model file that is missing, corrupt, truncated, foreign or non-finite."""


class DataError(UavflError, RuntimeError):
    """A UAV's own data cannot be read or exchanged."""


class DataLogError(DataError):
    """A UAV's measurement log on disk is unreadable or inconsistent."""


class WireError(DataError):
    """The ClientApp <-> UAV worker socket failed or carried a bad message."""


class PackingError(UavflError, ValueError):
    """Weights that do not match the model's flat float32 layout."""


class FederationError(UavflError, RuntimeError):
    """Something on the Flower side failed."""


class LaunchError(FederationError):
    """A process of a local federation failed to start or died."""


class FlowerCommandError(FederationError):
    """The `flwr` CLI failed, e.g. because the SuperLink cannot be reached."""


class UnsupportedFlowerError(FederationError):
    """The installed Flower is not a release uavfl was tested on (common/flower_compat.py
    TESTED_FLOWER): its internals may differ, so the warm executor refuses to start."""


class RoundFailed(FederationError):
    """A round got fewer answers than min-uavs; the last good model is kept."""


class PlanFailure(UavflError):
    """No path for this request: `reason` says why, `min_feasible_p0` what would work."""

    def __init__(self, reason: str, message: str, min_feasible_p0: float | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.min_feasible_p0 = min_feasible_p0

    def to_dict(self) -> dict[str, object]:
        return {
            "reason": self.reason,
            "message": self.message,
            "min_feasible_p0": self.min_feasible_p0,
        }


class ModelUnavailable(UavflError):
    """The planning service has no model to serve (yet, or it was refused)."""
