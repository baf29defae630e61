"""Local training: H mini-batch steps of the outage model on a UAV's own data.

The link mode trains on the paper's labels (cross-entropy against one fading draw's bit); the
RSRP mode on soft targets, the outage each measurement's report implies (common/rsrp.py), with
the same cross-entropy against the probability pair (t, 1 - t). Same network, same batches.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from uavfl.common.model import ModelSpec, OutageNet, build_model, get_weights, set_weights
from uavfl.common.runconfig import TrainConfig


class Trainer:
    """Keeps one network per model spec warm in memory (one torch thread: 2-core machine)."""

    def __init__(self) -> None:
        torch.set_num_threads(1)
        self._models: dict[ModelSpec, OutageNet] = {}
        self._loss = nn.CrossEntropyLoss()

    def model(self, spec: ModelSpec) -> OutageNet:
        if spec not in self._models:
            self._models[spec] = build_model(spec)
        return self._models[spec]

    def train(
        self,
        spec: ModelSpec,
        weights: dict[str, np.ndarray],
        xy: np.ndarray,
        labels: np.ndarray,
        cfg: TrainConfig,
        rng: np.random.Generator,
        targets: np.ndarray | None = None,
    ) -> tuple[dict[str, np.ndarray], float]:
        """Start from the global weights, run H steps; returns the new weights and mean loss.

        `targets` (n,): soft outage targets (the RSRP mode) instead of the labels' bits.
        """
        model = self.model(spec)
        set_weights(model, weights)
        model.train()
        params = list(model.parameters())
        opt: torch.optim.Optimizer
        if cfg.optimizer == "adam":
            opt = torch.optim.Adam(params, lr=cfg.learning_rate)
        else:
            momentum = cfg.momentum if cfg.optimizer == "momentum" else 0.0
            opt = torch.optim.SGD(params, lr=cfg.learning_rate, momentum=momentum)
        x_all = torch.from_numpy(np.asarray(xy, dtype=np.float32))
        y_all: torch.Tensor
        if targets is None:
            y_all = torch.from_numpy(np.asarray(labels, dtype=np.int64))
        else:  # class 0 is outage: the pair (P(outage), P(connected))
            t = np.clip(np.asarray(targets, dtype=np.float32), 0.0, 1.0)
            y_all = torch.from_numpy(np.column_stack([t, 1.0 - t]))
        n = x_all.shape[0]
        losses = []
        for _ in range(cfg.local_steps):
            idx = torch.from_numpy(rng.integers(0, n, size=min(cfg.batch_size, n)))
            opt.zero_grad(set_to_none=True)
            loss = self._loss(model(x_all[idx]), y_all[idx])
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        return get_weights(model), float(np.mean(losses))
