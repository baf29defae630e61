"""The training output folder: latest global model, per-round models, metrics rows, run info."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.modelfile import ModelMeta, atomic_write_bytes, encode_model

LATEST = "global_model.safetensors"
METRICS = "metrics.jsonl"
RUN_INFO = "run.json"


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

    def append_metrics(self, row: dict[str, Any]) -> None:
        line = (json.dumps(row, sort_keys=True) + "\n").encode()
        fd = os.open(self.metrics_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line)  # one write per row: readers see whole lines only
            os.fsync(fd)
        finally:
            os.close(fd)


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
