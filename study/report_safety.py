"""report.md's path-safety sections: waypoints in truth, the safety margin, the trade-off."""

from __future__ import annotations

import math

from uavfl.study.markdown import fmt, md_table
from uavfl.study.methods import DEFAULT_CONFIDENCE
from uavfl.study.pairs import SLACK, SLACK_PAIR_M
from uavfl.study.results import StudyResults
from uavfl.study.safety import SafetyRow
from uavfl.study.verdicts import tradeoff_cells, verdicts

SAFETY_HEADER = [
    "P0",
    "pairs",
    "planned",
    "not planned (reason: n)",
    "waypoints",
    "frac > P0",
    "frac > P0+0.02",
    "frac > P0+0.05",
    "paths with a waypoint > P0+0.05",
    "mean flight time s",
    "time / straight line",
]


def safety_cells(s: SafetyRow, with_margin: bool) -> list[str]:
    """One row of the safety table; with_margin adds the margin and the like-for-like columns."""
    fails = ", ".join(f"{k}: {v}" for k, v in sorted(s.failures.items())) or "-"
    head = [f"{s.p0:g}"] + ([f"{s.margin:g}"] if with_margin else [])
    cells = head + [
        str(s.pairs),
        str(s.planned),
        fails,
        str(s.waypoints),
        fmt(s.frac_over[0]),
        fmt(s.frac_over[1]),
        fmt(s.frac_over[2]),
        fmt(s.paths_over_005),
        fmt(s.flight_s, 1),
        fmt(s.ratio, 3),
    ]
    if with_margin:
        cells.append(str(s.common))
        pairs = zip(s.common_base, s.common_margin, strict=True)
        cells += [fmt(x) for pair in pairs for x in pair]
        cells.append(fmt(s.rel_time, 3))
    return cells


def safety_section(res: StudyResults) -> list[str]:
    """Path safety without a margin: planned on the learned map, checked in truth."""
    cfg, st = res.cfg, res.safety
    L = ["## Path safety (planned on the learned map, checked against the truth)", ""]
    L.append(
        f"Up to {cfg.pairs} random start/goal pairs per P0, each feasible in truth (both in "
        f"one connected region of the truth grid, >= {cfg.min_pair_m:.0f} m apart), planned "
        "with the RRT* (fast mode) on the learned model; the TRUE outage of every waypoint "
        f"by Monte Carlo ({cfg.waypoint_draws} draws, std error <= "
        f"{0.5 / math.sqrt(cfg.waypoint_draws):.3f}). Fractions are over all waypoints of "
        "the planned paths; time ratio = path length / straight line."
    )
    L.append("")
    L += [md_table(SAFETY_HEADER, [safety_cells(s, False) for s in st.safety]), ""]
    short = [p for p, n in st.pair_counts.items() if n < cfg.pairs]
    if short:
        L.append(
            f"Fewer truth-feasible pairs than asked at P0 = {', '.join(f'{p:g}' for p in short)} "
            f"(regions smaller than {cfg.min_pair_m:.0f} m on this grid)."
        )
        L.append("")
    return L


def margin_section(res: StudyResults) -> list[str]:
    """The same pairs planned at P0 - margin, judged against P0, like for like."""
    st = res.safety
    L = ["### Safety margin: plan at P0 - margin, judge against P0", ""]
    worst = max((s.frac_over[1] for s in st.safety if math.isfinite(s.frac_over[1])), default=0.0)
    L.append(
        f"Without a margin, up to {fmt(worst)} of the waypoints exceed P0 + 0.02 in truth"
        + "; the same pairs were planned again below P0. A margin also needs the endpoints "
        "below P0 - margin on the learned map, so it loses pairs: the '(common)' columns and "
        "'time vs no margin' compare the pairs planned both ways."
    )
    L.append("")
    mhdr = (
        SAFETY_HEADER[:1]
        + ["margin"]
        + SAFETY_HEADER[1:]
        + ["common pairs"]
        + [
            f"{w}: frac > {t} (common)"
            for t in ("P0", "P0+0.02", "P0+0.05")
            for w in ("no margin", "margin")
        ]
        + ["time vs no margin"]
    )
    L += [md_table(mhdr, [safety_cells(s, True) for s in st.margin_rows]), ""]
    for m in st.margin_rows:
        if m.common and math.isfinite(m.common_base[1]):
            L.append(
                f"- P0 = {m.p0:g}, margin {m.margin:g}: on the {m.common} pairs planned both "
                f"ways, waypoints above P0 in truth {fmt(m.common_base[0])} -> "
                f"{fmt(m.common_margin[0])}, above P0 + 0.02 {fmt(m.common_base[1])} -> "
                f"{fmt(m.common_margin[1])}, above P0 + 0.05 {fmt(m.common_base[2])} -> "
                f"{fmt(m.common_margin[2])}; flight time x {fmt(m.rel_time, 3)}; "
                f"{m.planned}/{m.pairs} pairs planned (without margin: "
                f"{next(s.planned for s in st.safety if s.p0 == m.p0)})."
            )
    L.append("")
    return L


TRADEOFF_HEADER = [
    "P0",
    "method",
    "pairs",
    "planned",
    "waypoints",
    "frac > P0",
    "frac > P0+0.02",
    "frac > P0+0.05",
    "paths with a waypoint > P0+0.02",
    "median length / no margin",
    "median expected outage time s",
    "median true outage time s",
    "not planned (reason: n)",
]


def tradeoff_section(res: StudyResults) -> list[str]:
    """Per P0: safety, availability and length of no margin, the best fixed margin and the
    calibrated bound at each confidence, on pairs feasible in truth with slack."""
    t = res.tradeoff
    if t is None:
        return []
    cfg = res.cfg
    L = ["## Safety trade-off: no margin, the best fixed margin, the calibrated bound", ""]
    L.append(
        f"Up to {cfg.pairs} pairs per P0 feasible in truth with slack: one connected region of "
        f"the TRUE map at P0 - {SLACK:g}, both ends at true outage <= P0 - {SLACK:g}, >= "
        f"{SLACK_PAIR_M:.0f} m apart where the region allows (pair seed {cfg.seed}). Each "
        "method plans the same pairs on the same learned model; every waypoint's TRUE outage "
        f"by Monte Carlo ({cfg.waypoint_draws} draws, 8 x more near a threshold). The bound is "
        f"the model's calibration ({res.calibration_source or 'none'}). Best fixed margin: "
        f"{t.margin_rule}. Expected outage time = sum over waypoints of outage x delta "
        "(predicted, and the same with the true outage); length ratio over the pairs planned "
        "both ways."
    )
    L.append("")
    rows = [
        [f"{r.p0:g}", *tradeoff_cells(r, fmt, fmt, planned_share=False, planning_ms=False)]
        for r in t.rows
    ]
    L += [md_table(TRADEOFF_HEADER, rows), ""]
    if "tradeoff" in res.figs:
        L += [f"![Safety trade-off]({res.figs['tradeoff']})", ""]
    for r in t.rows:
        if r.method.confidence == DEFAULT_CONFIDENCE:
            checks = "; ".join(
                f"{what}: {'PASS' if ok else 'FAIL'} ({v})" for what, (ok, v) in verdicts(r).items()
            )
            L.append(f"- P0 = {r.p0:g}, bound at c = {DEFAULT_CONFIDENCE:g}: {checks}.")
    L.append("")
    return L
