"""Reliability of the global model on held-out measurements: Brier, ECE, the diagram."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from uavfl.common.files import atomic_write_bytes

RELIABILITY_JSON = "reliability.json"
RELIABILITY_PNG = "reliability.png"


def reliability_summary(
    hist: dict[str, np.ndarray], count: int, sq_err: float, model_round: int
) -> dict[str, Any]:
    """The JSON-able diagram of a summed histogram (common/calibration.reliability_sums).

    brier = sum (p - y)^2 / n over the held-out rows; ece = sum_b n_b |mean p_b - mean y_b| / n
    (the expected calibration error over the equal-width bins of p).
    """
    n_b = np.asarray(hist["count"], dtype=np.float64)
    bins = len(n_b)
    edges = np.linspace(0.0, 1.0, bins + 1)
    gap = np.abs(np.asarray(hist["pred_sum"]) - np.asarray(hist["outage_sum"]))
    total = float(n_b.sum())
    rows = [
        {
            "lo": float(edges[b]),
            "hi": float(edges[b + 1]),
            "count": int(n_b[b]),
            "mean_pred": float(hist["pred_sum"][b] / n_b[b]) if n_b[b] else None,
            "observed": float(hist["outage_sum"][b] / n_b[b]) if n_b[b] else None,
        }
        for b in range(bins)
    ]
    return {
        "round": int(model_round),
        "count": int(count),
        "brier": float(sq_err / count) if count else None,
        "ece": float(gap.sum() / total) if total else None,
        "bins": rows,
    }


def write_reliability(out_dir: str | Path, summary: dict[str, Any]) -> Path:
    path = Path(out_dir) / RELIABILITY_JSON
    atomic_write_bytes(path, json.dumps(summary, indent=1).encode())
    return path


def plot_reliability(out_dir: str | Path) -> Path | None:
    """reliability.png from the folder's reliability.json (None when there is none)."""
    src = Path(out_dir) / RELIABILITY_JSON
    if not src.is_file():
        return None
    data = json.loads(src.read_text())
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = [b for b in data["bins"] if b["count"]]
    fig, (ax, axn) = plt.subplots(
        2, 1, figsize=(5.5, 6.2), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly calibrated")
    if bins:
        ax.plot(
            [b["mean_pred"] for b in bins],
            [b["observed"] for b in bins],
            "o-",
            color="tab:blue",
            label="global model",
        )
    ax.set_ylabel("observed outage frequency")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    brier, ece = data.get("brier"), data.get("ece")
    stats = "" if brier is None else f"; Brier {brier:.4f}, ECE {ece:.4f}"
    ax.set_title(
        f"Reliability on held-out measurements, round {data['round']}\n"
        f"{data['count']} held-out rows, all UAVs{stats}",
        fontsize=9,
    )
    ax.legend(loc="upper left", fontsize=8)
    centres = [(b["lo"] + b["hi"]) / 2 for b in data["bins"]]
    width = data["bins"][0]["hi"] - data["bins"][0]["lo"] if data["bins"] else 0.05
    axn.bar(centres, [b["count"] for b in data["bins"]], width=0.9 * width, color="tab:gray")
    axn.set_yscale("log", nonpositive="clip")
    axn.set_ylabel("count")
    axn.set_xlabel("predicted outage")
    fig.tight_layout()
    dest = Path(out_dir) / RELIABILITY_PNG
    tmp = dest.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(dest)
    return dest
