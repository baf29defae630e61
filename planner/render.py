"""The predicted outage grid as a PNG (matplotlib's Agg canvas, no pyplot state)."""

from __future__ import annotations

import io

import numpy as np

from uavfl.planner.model_store import Served


def outage_png(grid: np.ndarray, width: float, length: float, cur: Served) -> bytes:
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state: safe across threads

    fig = Figure(figsize=(6, 5), dpi=100)
    ax = fig.add_subplot()
    im = ax.imshow(
        grid, origin="lower", extent=(0, width, 0, length), vmin=0, vmax=1, cmap="viridis_r"
    )
    fig.colorbar(im, ax=ax, label="predicted outage")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"model {cur.meta.version} (round {cur.meta.round})")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
