"""The outage model: the paper's MLP (2 -> 256 -> 256 -> 256 -> 2) behind an input encoding.

Deviation from the paper, documented: besides the plain normalised (x, y) input
(`encoding="none"`, the paper's), a fixed random Fourier-feature encoding
(`encoding="fourier"`, Tancik et al. 2020) may be put in front of the same hidden layers. The
coverage map has sharp features around each GBS that a plain ReLU MLP learns slowly; the encoding
is fixed (derived from a seed, never trained or federated), so FedAvg still averages exactly the
paper's trainable layers. Class 0 is outage (label 0), class 1 is connected.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

# the spec lives in a torch-free module; re-exported here, where the network is
from uavfl.common.modelspec import ENCODINGS as ENCODINGS
from uavfl.common.modelspec import ModelSpec as ModelSpec

HIDDEN = 256
NUM_HIDDEN_LAYERS = 3


class OutageNet(nn.Module):
    """MLP over area coordinates in metres; forward() returns the 2 class logits."""

    center: torch.Tensor
    half_extent: torch.Tensor
    fourier_b: torch.Tensor

    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        self.spec = spec
        half = torch.tensor([spec.width_m / 2.0, spec.length_m / 2.0], dtype=torch.float32)
        # Normalisation and encoding are fixed buffers, not parameters: never averaged.
        self.register_buffer("center", half.clone(), persistent=False)
        self.register_buffer("half_extent", half.clone(), persistent=False)
        if spec.encoding == "fourier":
            gen = torch.Generator().manual_seed(spec.encoding_seed)
            b = torch.randn(2, spec.fourier_features, generator=gen) * spec.fourier_scale
            self.register_buffer("fourier_b", b, persistent=False)
        layers: list[nn.Module] = []
        width = spec.input_dim
        for _ in range(NUM_HIDDEN_LAYERS):
            layers += [nn.Linear(width, HIDDEN), nn.ReLU()]
            width = HIDDEN
        layers.append(nn.Linear(width, 2))
        self.mlp = nn.Sequential(*layers)

    def encode(self, xy_m: torch.Tensor) -> torch.Tensor:
        z = (xy_m - self.center) / self.half_extent  # metres -> [-1, 1]
        if self.spec.encoding == "none":
            return z
        proj = 2.0 * torch.pi * (z @ self.fourier_b)
        return torch.cat([torch.sin(proj), torch.cos(proj)], dim=-1)

    def forward(self, xy_m: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.encode(xy_m))


def build_model(spec: ModelSpec, init_seed: int = 0) -> OutageNet:
    """A freshly initialised network, deterministic in init_seed."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(init_seed)
        return OutageNet(spec)


def get_weights(model: OutageNet) -> dict[str, np.ndarray]:
    """The trainable weights (what is federated), as float32 numpy arrays."""
    return {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}


def set_weights(model: OutageNet, weights: dict[str, np.ndarray]) -> None:
    """Load weights; the names and shapes must match exactly."""
    own = model.state_dict()
    if set(weights) != set(own):
        raise ValueError(
            f"weight names differ: missing {sorted(set(own) - set(weights))}, "
            f"unexpected {sorted(set(weights) - set(own))}"
        )
    for k, v in weights.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise ValueError(f"weight {k}: shape {tuple(v.shape)} != {tuple(own[k].shape)}")
    model.load_state_dict(
        {k: torch.tensor(np.asarray(v, dtype=np.float32)) for k, v in weights.items()}
    )


@torch.no_grad()
def predict_outage(model: OutageNet, xy_m: np.ndarray, batch: int = 65_536) -> np.ndarray:
    """Predicted outage probability P(theta, q) for points (n, 2) in metres."""
    pts = np.asarray(xy_m, dtype=np.float32).reshape(-1, 2)
    out = np.empty(pts.shape[0], dtype=np.float64)
    model.eval()
    for lo in range(0, pts.shape[0], batch):
        logits = model(torch.from_numpy(pts[lo : lo + batch]))
        out[lo : lo + batch] = torch.softmax(logits, dim=-1)[:, 0].double().numpy()
    return out
