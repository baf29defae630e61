"""The outage map the planner works on: an exact outage callable plus rasters of it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from uavfl.common.area import inside_area

# (n, 2) points in metres -> (n,) predicted outage probabilities
OutageFn = Callable[[np.ndarray], np.ndarray]

# Raster points are evaluated in blocks: a 4,096-point block keeps the MLP's 256-wide activations
# (4 MB) in cache, where 65,536 points (64 MB a layer) made the 1M-corner raster cost 6.4 CPU s
# instead of 4.5 (same numbers, bit for bit: measured on the paper-configuration model).
_BLOCK = 4_096


@dataclass(frozen=True, eq=False)
class OutageMap:
    """Rasters of `fn` over [0, width] x [0, length] in cells (iy, ix).

    `upper[iy, ix]` is the largest outage at the cell's four corners: for a function that is
    close to linear across a cell (the trained MLP is, at 10-25 m) that is the largest outage
    anywhere in the cell, so a cell with `upper <= P0` is connected everywhere. `values` is
    the mean of the corners (the cell's typical outage). The rasters only guide the search;
    `exact` is the authority every returned waypoint is checked against.
    """

    width_m: float
    length_m: float
    values: np.ndarray  # (ny, nx) float64
    upper: np.ndarray  # (ny, nx) float64
    fn: OutageFn

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    @property
    def cell_x(self) -> float:
        return self.width_m / self.values.shape[1]

    @property
    def cell_y(self) -> float:
        return self.length_m / self.values.shape[0]

    @property
    def xs(self) -> np.ndarray:
        return (np.arange(self.values.shape[1]) + 0.5) * self.cell_x

    @property
    def ys(self) -> np.ndarray:
        return (np.arange(self.values.shape[0]) + 0.5) * self.cell_y

    def exact(self, xy: np.ndarray) -> np.ndarray:
        """Outage at the given points through the model itself."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] == 0:
            return np.empty(0)
        return np.asarray(self.fn(pts), dtype=np.float64).reshape(-1)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of points inside the area (common/area.py, the one definition)."""
        return inside_area(xy, self.width_m, self.length_m)

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(iy, ix) of the cells holding the points (the far edges belong to the last cells)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ny, nx = self.values.shape
        ix = np.clip(np.floor(xy[:, 0] / self.cell_x).astype(np.int64), 0, nx - 1)
        iy = np.clip(np.floor(xy[:, 1] / self.cell_y).astype(np.int64), 0, ny - 1)
        return iy, ix

    def cell_center(self, iy: int, ix: int) -> tuple[float, float]:
        return ((ix + 0.5) * self.cell_x, (iy + 0.5) * self.cell_y)

    def free_mask(self, p0: float) -> np.ndarray:
        """Cells connected everywhere at p0 (a fresh, writable array)."""
        return self.upper <= p0


def build_map(
    fn: OutageFn,
    width_m: float,
    length_m: float,
    cell_m: float,
    before_block: Callable[[], None] | None = None,
) -> OutageMap:
    """Evaluate fn at the corners of square-ish cells of about cell_m over the area
    (`before_block`, if given, is called before each block of points: planner/idle_cores.py)."""
    if not (cell_m > 0 and np.isfinite(cell_m)):
        raise ValueError(f"cell_m must be a positive number, got {cell_m}")
    nx = max(1, round(width_m / cell_m))
    ny = max(1, round(length_m / cell_m))
    xs = np.linspace(0.0, width_m, nx + 1)
    ys = np.linspace(0.0, length_m, ny + 1)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    vals = np.empty(pts.shape[0])
    for lo in range(0, pts.shape[0], _BLOCK):
        if before_block is not None:
            before_block()
        vals[lo : lo + _BLOCK] = np.asarray(fn(pts[lo : lo + _BLOCK]), dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(vals)):
        raise ValueError("the outage function returned non-finite values")
    c = vals.reshape(ny + 1, nx + 1)
    corners = np.stack([c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]])
    return OutageMap(width_m, length_m, corners.mean(axis=0), corners.max(axis=0), fn)


def model_outage_fn(model: object) -> OutageFn:
    """The exact outage callable of a trained OutageNet (torch imported lazily).

    Evaluated without autograd (the same numbers as common.model.predict_outage, minus the graph
    bookkeeping that made a 25-point call cost ~10x more)."""
    import torch

    from uavfl.common.model import predict_outage

    def fn(xy: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return predict_outage(model, xy)  # type: ignore[arg-type]

    return fn
