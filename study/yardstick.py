"""The common yardstick of Figs. 3/4: every run's model scored on one fixed held-out truth grid."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavfl.common.model import ModelSpec
from uavfl.common.truth import TruthGrid

Weights = dict[str, np.ndarray]


@dataclass(frozen=True)
class Yardstick:
    """The same points and true outage for every run: no run sees these (they are not
    measurements), so runs with different data, U and H are scored on one scale."""

    points: np.ndarray  # (n, 2) m
    outage: np.ndarray  # (n,) true outage probability

    @classmethod
    def from_truth(cls, truth: TruthGrid) -> Yardstick:
        return cls(truth.points, truth.outage.ravel().astype(np.float64))

    @property
    def entropy(self) -> float:
        """The cross-entropy of the truth itself: the floor no model can go below."""
        t = np.clip(self.outage, 1e-7, 1 - 1e-7)
        return float(np.mean(-(t * np.log(t) + (1 - t) * np.log(1 - t))))

    def score(self, spec: ModelSpec, weights: Weights) -> tuple[float, float]:
        """(cross-entropy against the true outage probability, MAE vs the truth)."""
        from uavfl.common.model import build_model, predict_outage, set_weights
        from uavfl.common.truth import map_errors

        model = build_model(spec)
        set_weights(model, weights)
        e = map_errors(predict_outage(model, self.points), self.outage)
        return e["cross_entropy"], e["mae"]


@dataclass
class Scores:
    """A run's yardstick per round (round r at index r - 1)."""

    ce: list[float]
    mae: list[float]

    def add(self, ce_mae: tuple[float, float]) -> None:
        self.ce.append(ce_mae[0])
        self.mae.append(ce_mae[1])


def score_round_files(ys: Yardstick, out_dir: Path, rounds: int) -> Scores:
    """A Flower run's yardstick from its per-round model files (models/round-XXXX, save-every
    1); a missing round file is an error, not a gap."""
    from uavfl.common.errors import DataLogError
    from uavfl.common.model import get_weights
    from uavfl.common.modelfile import load_model

    s = Scores([], [])
    for r in range(1, rounds + 1):
        f = Path(out_dir) / "models" / f"round-{r:04d}.safetensors"
        if not f.is_file():
            raise DataLogError(f"{f}: no model file of round {r} (train with save-every 1)")
        model, meta = load_model(f)
        s.add(ys.score(meta.spec, get_weights(model)))
    return s
