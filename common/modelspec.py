"""What rebuilds the outage model's network (area normalisation, input encoding), without torch.

Kept apart from common/model.py so that what only reads or validates a spec (the run config, the
`uavfl` command line) does not import torch: ~1.4 s before `uavfl demo` or `uavfl train` could
start anything.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

ENCODINGS = ("none", "fourier")


@dataclass(frozen=True)
class ModelSpec:
    """What is needed to rebuild the network: area normalisation and input encoding."""

    width_m: float = 10_000.0
    length_m: float = 10_000.0
    encoding: str = "fourier"
    fourier_features: int = 64
    fourier_scale: float = 1.5
    encoding_seed: int = 0

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {self.encoding!r}")
        if self.encoding == "fourier" and not (1 <= self.fourier_features <= 4096):
            raise ValueError("fourier_features must be in [1, 4096]")

    def to_dict(self) -> dict[str, float | int | str]:
        return asdict(self)

    @property
    def input_dim(self) -> int:
        return 2 if self.encoding == "none" else 2 * self.fourier_features
