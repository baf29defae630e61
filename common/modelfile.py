"""The model file: safetensors weights plus metadata, written atomically, verified on load."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from uavfl.common.calibration import Calibration
from uavfl.common.conformal import KIND as CONFORMAL_KIND
from uavfl.common.conformal import ConformalCalibration
from uavfl.common.errors import ModelFileError
from uavfl.common.files import atomic_write_bytes
from uavfl.common.modelspec import ModelSpec

if TYPE_CHECKING:
    from uavfl.common.model import OutageNet

FORMAT = "uavfl-outage-model"
FORMAT_VERSION = "2"  # 2: optional calibration block (common/calibration.py)
# 3: the calibration block may be the RSRP mode's conformal one (common/conformal.py); a file
# is written as 3 only when it is, so a link-mode file stays readable by older uavfl
CONFORMAL_FORMAT_VERSION = "3"
# 4: the conformal block has the edge zone's rows (common/conformal_support.py), which a reader
# of 3 would take for prediction bins: written only then, so an older uavfl refuses it clearly
ZONED_FORMAT_VERSION = "4"
READABLE_VERSIONS = ("1", "2", "3", "4")
AnyCalibration = Calibration | ConformalCalibration
CALIBRATION_PREFIX = "calibration."
MAX_FILE_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class ModelMeta:
    """Metadata carried inside every model file."""

    round: int
    scenario_name: str
    scenario_sha256: str
    spec: ModelSpec
    created_at: str = field(default_factory=lambda: datetime.now(UTC).isoformat())
    metrics: dict[str, float] = field(default_factory=dict)
    version: str = ""  # filled in from the weights when saved
    # the upper confidence bound learned from held-out measurements; None: the model has none
    calibration: AnyCalibration | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "round": self.round,
            "created_at": self.created_at,
            "scenario_name": self.scenario_name,
            "scenario_sha256": self.scenario_sha256,
            "spec": self.spec.to_dict(),
            "metrics": dict(self.metrics),
            "calibration": None if self.calibration is None else self.calibration.header(),
        }


def _weights_digest(weights: dict[str, np.ndarray]) -> str:
    return _digest(weights, np.float32)


def _digest(arrays: dict[str, np.ndarray], dtype: Any = None) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        arr = np.ascontiguousarray(arrays[k], dtype=dtype)
        h.update(k.encode())
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def function_digest(weights: dict[str, np.ndarray], spec: ModelSpec) -> str:
    """A digest of what a model computes: its weights and its spec, not its round, metrics or
    calibration. Two files with the same function digest give the same outage everywhere (a
    round's uncalibrated checkpoint and its calibrated model, say), so one raster serves both."""
    spec_json = json.dumps(spec.to_dict(), sort_keys=True)
    return hashlib.sha256(f"{_weights_digest(weights)}|{spec_json}".encode()).hexdigest()


def encode_model(weights: dict[str, np.ndarray], meta: ModelMeta) -> tuple[bytes, ModelMeta]:
    """Serialise weights + metadata; returns the bytes and the metadata with its version."""
    for k, v in weights.items():
        if not np.all(np.isfinite(v)):
            raise ModelFileError(f"refusing to write a model with non-finite weights in {k}")
    if any(k.startswith(CALIBRATION_PREFIX) for k in weights):
        raise ModelFileError(f"weight names must not start with {CALIBRATION_PREFIX!r}")
    digest = _weights_digest(weights)
    meta = ModelMeta(
        round=meta.round,
        scenario_name=meta.scenario_name,
        scenario_sha256=meta.scenario_sha256,
        spec=meta.spec,
        created_at=meta.created_at,
        metrics=meta.metrics,
        version=f"r{meta.round:04d}-{digest[:12]}",
        calibration=meta.calibration,
    )
    header = {
        "format": FORMAT,
        "format_version": _format_version(meta.calibration),
        "weights_sha256": digest,
        "meta": json.dumps(meta.to_dict(), sort_keys=True),
    }
    tensors: dict[str, np.ndarray] = {
        k: np.ascontiguousarray(v, dtype=np.float32) for k, v in weights.items()
    }
    if meta.calibration is not None:
        cal = meta.calibration.to_tensors()
        header["calibration_sha256"] = _digest(cal)
        tensors.update(cal)
    return st_save(tensors, metadata=header), meta


def save_model(path: str | Path, weights: dict[str, np.ndarray], meta: ModelMeta) -> ModelMeta:
    """Atomically write a model file; a failure leaves any previous file untouched."""
    data, meta = encode_model(weights, meta)
    atomic_write_bytes(Path(path), data)
    return meta


def _read_header(data: bytes) -> dict[str, str]:
    if len(data) < 8:
        raise ModelFileError("file is too short to be a model file")
    n = int.from_bytes(data[:8], "little")
    if n <= 0 or n > len(data) - 8 or n > 10_000_000:
        raise ModelFileError("not a safetensors file (bad header length)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"not a safetensors file (header is not JSON: {err})") from err
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise ModelFileError("safetensors file without metadata: not a uavfl model file")
    return meta


def decode_model(data: bytes, source: str = "<bytes>") -> tuple[dict[str, np.ndarray], ModelMeta]:
    """Parse and verify model bytes; raises ModelFileError saying what is wrong."""
    try:
        header = _read_header(data)
        if header.get("format") != FORMAT:
            raise ModelFileError(
                f"foreign file: format is {header.get('format')!r}, not {FORMAT!r}"
            )
        if header.get("format_version") not in READABLE_VERSIONS:
            raise ModelFileError(
                f"unsupported format_version {header.get('format_version')!r} "
                f"(this uavfl reads {', '.join(READABLE_VERSIONS)})"
            )
        try:
            tensors = st_load(data)
        except SafetensorError as err:
            raise ModelFileError(f"corrupt tensor data: {err}") from err
        weights = {k: v for k, v in tensors.items() if not k.startswith(CALIBRATION_PREFIX)}
        cal_tensors = {k: v for k, v in tensors.items() if k.startswith(CALIBRATION_PREFIX)}
        if _weights_digest(weights) != header.get("weights_sha256"):
            raise ModelFileError("weights do not match their sha256: the file is corrupt")
        raw = json.loads(header["meta"])
        calibration: AnyCalibration | None = None
        if raw.get("calibration") is not None:
            if _digest(cal_tensors) != header.get("calibration_sha256"):
                raise ModelFileError("calibration does not match its sha256: the file is corrupt")
            cal_header = raw["calibration"]
            if isinstance(cal_header, dict) and cal_header.get("kind") == CONFORMAL_KIND:
                calibration = ConformalCalibration.from_parts(cal_header, cal_tensors)
            else:
                calibration = Calibration.from_parts(cal_header, cal_tensors)
        elif cal_tensors:
            raise ModelFileError("calibration tensors without their header: the file is corrupt")
        meta = ModelMeta(
            round=int(raw["round"]),
            scenario_name=str(raw["scenario_name"]),
            scenario_sha256=str(raw["scenario_sha256"]),
            spec=ModelSpec(**raw["spec"]),
            created_at=str(raw["created_at"]),
            metrics={str(k): float(v) for k, v in raw.get("metrics", {}).items()},
            version=str(raw["version"]),
            calibration=calibration,
        )
    except ModelFileError as err:
        raise ModelFileError(f"{source}: {err}") from None
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{source}: bad metadata ({type(err).__name__}: {err})") from None
    return weights, meta


def load_model(path: str | Path) -> tuple[OutageNet, ModelMeta]:
    """Load a model file into a ready-to-predict network; refuses corrupt or foreign files."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"{p}: no such model file (train one with `uavfl train`)")
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ModelFileError(f"{p}: larger than {MAX_FILE_BYTES} bytes, not a uavfl model")
    weights, meta = decode_model(p.read_bytes(), source=str(p))
    # torch only here: reading, writing and checking a model file need numpy alone, so a
    # process that never runs the model (the launcher, `uavfl demo` until its map) never
    # imports torch (~2 s of one core at start-up)
    from uavfl.common.model import build_model, set_weights

    model = build_model(meta.spec)
    try:
        set_weights(model, weights)
    except ValueError as err:
        raise ModelFileError(f"{p}: weights do not fit the declared model: {err}") from None
    model.eval()
    return model, meta


def _format_version(calibration: AnyCalibration | None) -> str:
    """The oldest format that holds this calibration (so older readers keep what they can)."""
    if isinstance(calibration, ConformalCalibration):
        return ZONED_FORMAT_VERSION if calibration.zones > 1 else CONFORMAL_FORMAT_VERSION
    return FORMAT_VERSION
