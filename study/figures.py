"""Matplotlib figures: GBS layout, coverage maps, paths, loss curves (PNG, headless)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from uavfl.common.scenario import Scenario  # noqa: E402

KM = 1000.0


def _extent(scn: Scenario) -> tuple[float, float, float, float]:
    return (0.0, scn.width_m / KM, 0.0, scn.length_m / KM)


def _gbs(ax: plt.Axes, scn: Scenario) -> None:
    xy = scn.gbs_xy / KM
    ax.scatter(
        xy[:, 0], xy[:, 1], marker="^", s=60, c="black", edgecolors="white", label="GBS", zorder=5
    )


def _finish(ax: plt.Axes) -> None:
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_aspect("equal")


def coverage_axes(
    ax: plt.Axes, scn: Scenario, coverage: np.ndarray, title: str, p0: float | None = None
) -> matplotlib.image.AxesImage:
    """Coverage (1 - outage) as an image on a cell-centred grid, GBSs on top."""
    im = ax.imshow(coverage, origin="lower", extent=_extent(scn), vmin=0, vmax=1, cmap="viridis")
    if p0 is not None:
        n_y, n_x = coverage.shape
        xs = (np.arange(n_x) + 0.5) * scn.width_m / n_x / KM
        ys = (np.arange(n_y) + 0.5) * scn.length_m / n_y / KM
        ax.contour(xs, ys, coverage, levels=[1 - p0], colors="white", linewidths=0.8)
    _gbs(ax, scn)
    ax.set_title(title)
    _finish(ax)
    return im


def save_map_with_path(
    path: Path,
    scn: Scenario,
    coverage: np.ndarray,
    waypoints: np.ndarray | None,
    p0: float,
    title: str,
) -> Path:
    """One map: the learned coverage, the region connected at P0 outlined, and the path."""
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    im = coverage_axes(ax, scn, coverage, title, p0)
    if waypoints is not None and len(waypoints):
        w = np.asarray(waypoints) / KM
        ax.plot(w[:, 0], w[:, 1], "-", c="red", lw=1.8, label="path", zorder=6)
        ax.plot(*w[0], "o", c="white", mec="red", ms=8, label="start", zorder=7)
        ax.plot(*w[-1], "*", c="white", mec="red", ms=13, label="goal", zorder=7)
    fig.colorbar(im, ax=ax, label="coverage probability 1 - P_out")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_layout(path: Path, scn: Scenario) -> Path:
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    _gbs(ax, scn)
    for i, g in enumerate(scn.gbs):
        ax.annotate(
            str(i), (g.x_m / KM, g.y_m / KM), textcoords="offset points", xytext=(4, 4), fontsize=7
        )
    ax.set_xlim(0, scn.width_m / KM)
    ax.set_ylim(0, scn.length_m / KM)
    ax.grid(alpha=0.3)
    ax.set_title(f"Fig. 2a: GBS layout ({scn.name}, {len(scn.gbs)} GBSs)")
    _finish(ax)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_learned_vs_truth(
    path: Path, scn: Scenario, learned: np.ndarray, truth: np.ndarray
) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(16, 5), dpi=100)
    im = coverage_axes(axes[0], scn, 1 - learned, "Fig. 2b: learned coverage (FL)")
    coverage_axes(axes[1], scn, 1 - truth, "ground-truth coverage (Monte Carlo)")
    fig.colorbar(im, ax=axes[:2], label="1 - P_out", shrink=0.8)
    diff = axes[2].imshow(
        learned - truth, origin="lower", extent=_extent(scn), cmap="RdBu_r", vmin=-0.3, vmax=0.3
    )
    _gbs(axes[2], scn)
    axes[2].set_title("predicted - true outage")
    _finish(axes[2])
    fig.colorbar(diff, ax=axes[2], shrink=0.8)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def save_yardstick_curves(
    path: Path,
    curves: dict[str, tuple[Sequence[float], Sequence[float], Sequence[float]]],
    title: str,
    floor: float,
) -> Path:
    """Figs. 3/4: per run (label -> cross-entropy vs truth, MAE vs truth, training loss, each
    per round) the common yardstick in the first two panels, the training loss in the third."""
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), dpi=110)
    panels = (
        "cross-entropy vs true outage (held-out grid)",
        "MAE vs truth (held-out grid)",
        "training loss (each run's own data)",
    )
    for k, (ax, ylabel) in enumerate(zip(axes, panels, strict=True)):
        for label, ys in curves.items():
            ax.plot(np.arange(1, len(ys[k]) + 1), ys[k], label=label)
        if k == 0:
            ax.axhline(floor, ls="--", c="grey", lw=0.8, label="floor (entropy of truth)")
        ax.set_xlabel("round")
        ax.set_ylabel(ylabel)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_path_vs_truth(
    path: Path,
    scn: Scenario,
    coverage: np.ndarray,
    truth_outage: np.ndarray,
    waypoints: np.ndarray | None,
    p0: float,
    title: str,
    endpoints: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> Path:
    """Fig. 5: learned coverage with its P0 region (white), the TRUE P0 region (dashed orange),
    the path, and the start/goal even when the learned map joins no path."""
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    im = coverage_axes(ax, scn, coverage, title, p0)
    n_y, n_x = truth_outage.shape
    xs = (np.arange(n_x) + 0.5) * scn.width_m / n_x / KM
    ys = (np.arange(n_y) + 0.5) * scn.length_m / n_y / KM
    ax.contour(xs, ys, truth_outage, levels=[p0], colors="orange", linewidths=1.0, linestyles="--")
    handles = [
        Line2D([], [], c="white", lw=1, label="learned: P_out = P0"),
        Line2D([], [], c="orange", lw=1, ls="--", label="truth: P_out = P0"),
    ]
    if waypoints is not None and len(waypoints):
        w = np.asarray(waypoints) / KM
        (line,) = ax.plot(w[:, 0], w[:, 1], "-", c="red", lw=1.8, label="path", zorder=6)
        handles.append(line)
    if endpoints is not None:
        (s,) = ax.plot(
            *np.asarray(endpoints[0]) / KM, "o", c="white", mec="red", ms=8, label="start", zorder=7
        )
        (g,) = ax.plot(
            *np.asarray(endpoints[1]) / KM, "*", c="white", mec="red", ms=13, label="goal", zorder=7
        )
        handles += [s, g]
    fig.colorbar(im, ax=ax, label="learned coverage probability 1 - P_out")
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _buildings_axes(ax: plt.Axes, buildings: np.ndarray, window: tuple[float, ...]) -> None:
    """Footprints inside window (x0, y0, x1, y1 in m), grey by height (darker = taller)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    x0, y0, x1, y1 = window
    b = np.asarray(buildings, dtype=np.float64).reshape(-1, 5)
    b = b[(b[:, 2] > x0) & (b[:, 0] < x1) & (b[:, 3] > y0) & (b[:, 1] < y1)]
    if not len(b):
        return
    rects = [Rectangle((r[0] / KM, r[1] / KM), (r[2] - r[0]) / KM, (r[3] - r[1]) / KM) for r in b]
    top = max(float(b[:, 4].max()), 1.0)
    shade = plt.get_cmap("Greys")(0.35 + 0.6 * b[:, 4] / top)
    shade[:, 3] = 0.8
    ax.add_collection(PatchCollection(rects, facecolor=shade, edgecolor="none", zorder=3))


def save_truth_vs_learned_with_path(
    path: Path,
    scn: Scenario,
    truth: np.ndarray,
    learned: np.ndarray,
    waypoints: np.ndarray,
    true_outage: np.ndarray,
    p0: float,
    buildings: np.ndarray,
    window: tuple[float, float, float, float],
    window_truth: np.ndarray,
    title: str = "",
) -> Path:
    """The true outage map beside the learned one (same colours), with the path planned on the
    learned map at P0 and its waypoints whose TRUE outage exceeds P0; a third panel zooms into
    `window` (x0, y0, x1, y1 in m, outlined on the maps) with the buildings over the fine true
    outage there (window_truth, cell-centred over the window)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 3, figsize=(16.5, 5.4), dpi=80)
    w = np.asarray(waypoints, dtype=np.float64) / KM
    bad = np.asarray(true_outage) > p0
    kw = dict(origin="lower", vmin=0.0, vmax=1.0, cmap="viridis_r", interpolation="nearest")
    x0, y0, x1, y1 = window
    for ax, grid, name in ((axes[0], truth, "true outage (Monte Carlo)"), (axes[1], learned, "")):
        im = ax.imshow(grid, extent=_extent(scn), **kw)
        ax.add_patch(
            Rectangle(
                (x0 / KM, y0 / KM),
                (x1 - x0) / KM,
                (y1 - y0) / KM,
                fill=False,
                ec="white",
                lw=1.4,
                zorder=4,
            )
        )
        _gbs(ax, scn)
        ax.set_title(name or "learned outage (federated model)")
        _finish(ax)
    axes[2].imshow(window_truth, extent=(x0 / KM, x1 / KM, y0 / KM, y1 / KM), **kw)
    _buildings_axes(axes[2], buildings, window)
    axes[2].set_xlim(x0 / KM, x1 / KM)
    axes[2].set_ylim(y0 / KM, y1 / KM)
    axes[2].set_title("white box: buildings over the true outage")
    _finish(axes[2])
    for ax in axes:
        ax.plot(w[:, 0], w[:, 1], "-", c="red", lw=1.6, zorder=6)
        ax.plot(w[bad, 0], w[bad, 1], "o", c="orange", mec="black", mew=0.4, ms=3.5, zorder=7)
        ax.plot(*w[0], "o", c="white", mec="red", ms=7, zorder=8)
        ax.plot(*w[-1], "*", c="white", mec="red", ms=12, zorder=8)
    handles = [
        Line2D([], [], c="red", lw=1.6, label=f"path planned on the learned map, P0 = {p0:g}"),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            c="orange",
            mec="black",
            ms=5,
            label="waypoint with true outage > P0",
        ),
        Line2D([], [], ls="", marker="s", c="0.45", ms=5, label="building (darker = taller)"),
    ]
    axes[2].legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)
    fig.colorbar(im, ax=axes, label="outage probability", shrink=0.85, pad=0.02)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def save_safety_tradeoff(
    path: Path, points: Sequence[tuple[float, str, float, float, float]]
) -> Path:
    """The safety trade-off, one panel per P0: pairs planned (availability) against the share
    of waypoints above P0 (filled) and above P0 + 0.02 (hollow) in truth, one colour per method;
    the dotted lines are the issue's targets (5%, 1%, 95% planned). `points`: (P0, method,
    fraction > P0, fraction > P0 + 0.02, fraction of pairs planned) per row."""
    p0s = sorted({p[0] for p in points})
    fig, axes = plt.subplots(1, max(1, len(p0s)), figsize=(5.2 * max(1, len(p0s)), 4.6), dpi=100)
    axes = np.atleast_1d(axes)

    # one colour per kind of method (the fixed margin's value differs between P0s)
    def kind(label: str) -> str:
        return "fixed margin" if label.startswith("fixed margin") else label

    kinds = list(dict.fromkeys(kind(p[1]) for p in points))
    colours = {k: plt.cm.tab10(i % 10) for i, k in enumerate(kinds)}
    for ax, p0 in zip(axes, p0s, strict=False):
        for _, label, over0, over2, planned in (p for p in points if p[0] == p0):
            f0, f2, y = 100 * over0, 100 * over2, 100 * planned
            c = colours[kind(label)]
            ax.plot([f2, f0], [y, y], "-", c=c, lw=1)
            ax.plot(f0, y, "o", c=c, ms=7, label=label)
            ax.plot(f2, y, "o", mfc="none", mec=c, ms=7)
        ax.axvline(5, c="grey", ls=":", lw=1)
        ax.axvline(1, c="grey", ls=":", lw=1)
        ax.axhline(95, c="grey", ls=":", lw=1)
        ax.set_xlabel("waypoints above P0 (filled) / P0 + 0.02 (hollow) in truth, %")
        ax.set_ylabel("pairs planned, %")
        ax.set_ylim(-3, 103)
        ax.set_xlim(left=-0.5)
        ax.set_title(f"P0 = {p0:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Safety vs availability: no margin, fixed margin, calibrated bound")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
