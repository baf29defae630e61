"""The training output folder: latest global model, per-round models, metrics rows, run info."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.errors import FederationError
from uavfl.common.files import atomic_write_bytes
from uavfl.common.modelfile import ModelMeta, decode_model, encode_model
from uavfl.common.runconfig import PLACEMENT_KEYS

LATEST = "global_model.safetensors"
METRICS = "metrics.jsonl"
RUN_INFO = "run.json"
PENDING_MODEL = "pending_round.safetensors"
PENDING_ROW = "pending_round.json"


class OutputFolder:
    """Writes are atomic: a reader never sees a half-written model or metrics row."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.models = self.root / "models"
        self.models.mkdir(parents=True, exist_ok=True)

    @property
    def latest(self) -> Path:
        return self.root / LATEST

    @property
    def metrics_path(self) -> Path:
        return self.root / METRICS

    def round_path(self, server_round: int) -> Path:
        return self.models / f"round-{server_round:04d}.safetensors"

    def write_run_info(self, info: dict[str, Any]) -> None:
        atomic_write_bytes(self.root / RUN_INFO, json.dumps(info, indent=2).encode())

    def save_round(
        self, weights: dict[str, np.ndarray], meta: ModelMeta, keep_round_file: bool
    ) -> ModelMeta:
        """Encode once (refusing non-finite weights), then write round file and latest."""
        data, meta = encode_model(weights, meta)
        if keep_round_file:
            atomic_write_bytes(self.round_path(meta.round), data)
        atomic_write_bytes(self.latest, data)
        return meta

    def save_pending(
        self, weights: dict[str, np.ndarray], meta: ModelMeta, row: dict[str, Any]
    ) -> None:
        """Checkpoint a round aggregated but not yet evaluated (its calibration comes with the
        next round's replies): written before the next round's messages go out, so a resumed
        run re-sends exactly the round the UAVs may have measured already (client/uav.py)."""
        data, meta = encode_model(weights, meta)
        atomic_write_bytes(self.root / PENDING_MODEL, data)
        atomic_write_bytes(
            self.root / PENDING_ROW, json.dumps({"round": meta.round, "row": row}).encode()
        )

    def clear_pending(self) -> None:
        """Drop the checkpoint once its round's row is written (a stale one is ignored anyway)."""
        for name in (PENDING_ROW, PENDING_MODEL):
            (self.root / name).unlink(missing_ok=True)

    def pending_round(self, last: int) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
        """(weights, metrics row) of round last + 1 if it was aggregated but not evaluated."""
        try:
            saved = json.loads((self.root / PENDING_ROW).read_bytes())
            path = self.root / PENDING_MODEL
            weights, meta = decode_model(path.read_bytes(), str(path))
        except (OSError, ValueError):  # none, or torn: the round was not checkpointed
            return None
        if int(saved.get("round", -1)) != last + 1 or meta.round != last + 1:
            return None
        return weights, dict(saved["row"])

    def resume_point(
        self, run_config: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, np.ndarray] | None]:
        """(last completed round, its global model), or (0, None) for a fresh folder.

        A round is complete once its metrics row is written (after its model file). A torn
        last row (a crash mid-write) is cut off. The folder's run config must be `run_config`
        (but for where it runs: PLACEMENT_KEYS), else resuming would change the run.
        """
        rows = read_metrics(self.root)
        if not rows:
            return 0, None
        self._cut_torn_row()
        if run_config is not None:
            saved = _saved_run_config(self.root)
            changed = sorted(
                k
                for k in set(saved) | set(run_config)
                if k not in PLACEMENT_KEYS and saved.get(k) != run_config.get(k)
            )
            if changed:
                raise FederationError(
                    f"{self.root} holds a run with other settings ({', '.join(changed)}); "
                    "resume it with its own settings or choose a new --out folder"
                )
        last = int(rows[-1]["round"])
        if [int(r["round"]) for r in rows] != list(range(1, last + 1)):
            raise FederationError(f"{self.metrics_path}: the rounds are not 1..{last}")
        for path in (self.latest, self.round_path(last)):
            if path.is_file():
                weights, meta = decode_model(path.read_bytes(), str(path))
                if meta.round == last:
                    return last, weights
        raise FederationError(
            f"{self.root}: no model file of round {last} (the last completed round) to resume from"
        )

    def _cut_torn_row(self) -> None:
        data = self.metrics_path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            with open(self.metrics_path, "r+b") as fh:
                fh.truncate(end)

    def append_metrics(self, row: dict[str, Any]) -> None:
        line = (json.dumps(row, sort_keys=True) + "\n").encode()
        fd = os.open(self.metrics_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line)  # one write per row: readers see whole lines only
            os.fsync(fd)
        finally:
            os.close(fd)


def _saved_run_config(root: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((root / RUN_INFO).read_text())["run_config"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise FederationError(f"{root / RUN_INFO}: no run config to resume with ({err})") from None


def read_run_config(root: str | Path) -> dict[str, Any]:
    """The run config a training output folder was started with (for `--resume`)."""
    return _saved_run_config(Path(root))


def read_metrics(root: str | Path) -> list[dict[str, Any]]:
    """All complete metrics rows of a training output folder (a torn last line is skipped)."""
    path = Path(root) / METRICS
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows
