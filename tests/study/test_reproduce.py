"""`uavfl reproduce --quick` end to end: every figure and the report, numbers finite, in range."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

FIGURES = (
    "fig2a_layout.png",
    "fig2b_learned_vs_truth.png",
    "fig3_loss_vs_H.png",
    "fig4_loss_vs_U.png",
    "fig5_path_p0_0.40.png",
    "fig5_path_p0_0.05.png",
    "fig5_path_p0_0.30.png",
    "safety_tradeoff.png",
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _uavfl(args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    """Run `uavfl ...` in its own session; on timeout the whole group is killed."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavfl", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"uavfl {' '.join(args)} did not finish in {timeout:.0f} s:\n{err[-3000:]}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("reproduce") / "out"
    res = _uavfl(["reproduce", "--quick", "--out", str(out)], timeout=540.0)
    assert res.returncode == 0, res.stderr[-4000:]
    return {"out": out, "stdout": res.stdout, "stderr": res.stderr}


def tables(md: str) -> dict[str, list[dict[str, str]]]:
    """Markdown tables keyed by the nearest heading above them; rows as header -> cell."""
    found: dict[str, list[dict[str, str]]] = {}
    heading = ""
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
        if line.startswith("|") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            header = [c.strip() for c in line.strip("|").split("|")]
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                cells = [c.strip() for c in lines[i].strip("|").split("|")]
                assert len(cells) == len(header), lines[i]
                rows.append(dict(zip(header, cells, strict=True)))
                i += 1
            found[heading] = rows
            continue
        i += 1
    return found


def num(cell: str) -> float | None:
    """A table cell as a number; None for 'n/a' (nothing to measure), error for garbage."""
    if cell == "n/a":
        return None
    value = float(cell)
    assert math.isfinite(value), cell
    return value


def table_with(tabs: dict[str, list[dict[str, str]]], word: str) -> list[dict[str, str]]:
    hits = [rows for head, rows in tabs.items() if word.lower() in head.lower()]
    assert len(hits) == 1, f"expected one table under a heading with {word!r}: {list(tabs)}"
    return hits[0]


@pytest.mark.federation
def test_every_figure_and_the_report_are_written(quick_run: dict[str, Any]) -> None:
    out: Path = quick_run["out"]
    report = (out / "report.md").read_text()
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 5000, f"{name} is suspiciously small ({len(data)} bytes)"
        assert f"]({name})" in report, f"report does not show {name}"
    assert str(out / "report.md") in quick_run["stdout"]


@pytest.mark.federation
def test_report_numbers_are_finite_and_in_range(quick_run: dict[str, Any]) -> None:
    report = (quick_run["out"] / "report.md").read_text()
    assert re.search(r"\b(nan|inf)\b", report.lower()) is None
    tabs = tables(report)

    losses = table_with(tabs, "Fig. 3")
    assert {r["sweep"] for r in losses} == {"H", "U"}
    assert {r["value"] for r in losses if r["sweep"] == "H"} == {"1", "5", "10", "20"}
    assert {r["value"] for r in losses if r["sweep"] == "U"} == {"2", "5", "10"}
    m = re.search(r"floor: the truth's own entropy, (\d+\.\d+)", report)
    assert m, "the yardstick's floor is not stated"
    floor = float(m.group(1))
    assert 0.0 < floor < math.log(2) + 1e-9
    for r in losses:
        v = num(r["final loss"])
        assert v is not None and 0.0 < v < 2.0, r
        # Gibbs: no model's cross-entropy against the truth is below the truth's own entropy
        ce, mae = num(r["cross-entropy vs truth"]), num(r["MAE vs truth"])
        assert ce is not None and floor - 1e-4 <= ce < 2.0, r
        assert mae is not None and 0.0 < mae < 1.0, r
    for key in ("H", "U"):
        assert re.search(rf"- Cross-entropy vs truth falls as {key} grows: (yes|only|no)", report)
        assert re.search(rf"- MAE vs truth falls as {key} grows: (yes|only|no)", report)

    cmp_rows = table_with(tabs, "centralised")
    names = [r["model"] for r in cmp_rows]
    assert any(n.startswith("Federated") for n in names)
    assert any(n.startswith("Centralised") for n in names)
    assert any(n.startswith("Local-only, best UAV by its own held-out") for n in names)
    assert any(n.startswith("Local-only, best UAV by the truth (oracle") for n in names)
    assert any(n.startswith("Local-only, mean") for n in names)
    # quick: U = 4, R = 5, H = 10; the fair baselines at the steps they claim
    steps = {r["model"]: int(r["gradient steps"]) for r in cmp_rows}
    assert steps["Centralised, R x H steps"] == 5 * 10
    assert steps["Centralised, U x R x H steps: equal gradient steps"] == 4 * 5 * 10
    assert all(v == 4 * 5 * 10 for n, v in steps.items() if n.startswith("Federated"))
    timed = [r for r in cmp_rows if r["model"].startswith("Centralised, equal wall time")]
    assert len(timed) == 1 and int(timed[0]["gradient steps"]) >= 5
    for r in cmp_rows:
        assert num(r["wall s"]) > 0.0  # type: ignore[operator]
        for col, cell in r.items():
            if col in ("model", "gradient steps", "wall s"):
                continue
            v = num(cell)
            assert v is not None and 0.0 <= v <= 1.0, (r["model"], col, cell)
        assert num(r["MAE"]) <= num(r["max error"])  # type: ignore[operator]
    # The baselines' in-process harness is the same algorithm as the Flower run.
    fl = {r["model"]: r for r in cmp_rows if r["model"].startswith("Federated")}
    assert len(fl) == 2
    a, b = fl.values()
    assert abs(num(a["MAE"]) - num(b["MAE"])) < 2e-3  # type: ignore[operator]
    m = re.search(r"largest per-round loss difference (\d+\.\d+)", report)
    assert m and float(m.group(1)) < 1e-3

    safety = table_with(tabs, "Path safety")
    margins = table_with(tabs, "Safety margin")
    assert [r["P0"] for r in safety] == ["0.2", "0.3", "0.4"]
    assert margins and {r["P0"] for r in margins} == {"0.2", "0.3", "0.4"}
    planned_total = 0
    for r in safety + margins:
        pairs, planned = int(r["pairs"]), int(r["planned"])
        assert pairs >= 1 and 0 <= planned <= pairs, r
        planned_total += planned
        fracs = [num(r[c]) for c in ("frac > P0", "frac > P0+0.02", "frac > P0+0.05")]
        if planned == 0:
            assert fracs == [None, None, None]
            continue
        assert int(r["waypoints"]) >= 2 * planned
        f0, f2, f5 = fracs
        assert f0 is not None and f2 is not None and f5 is not None
        assert 0.0 <= f5 <= f2 <= f0 <= 1.0, r
        frac_paths = num(r["paths with a waypoint > P0+0.05"])
        assert frac_paths is not None and 0.0 <= frac_paths <= 1.0
        ratio = num(r["time / straight line"])
        assert ratio is not None and 1.0 - 1e-6 <= ratio < 50.0, r
        flight = num(r["mean flight time s"])
        assert flight is not None and flight > 0.0
    assert planned_total > 0, "no path was planned at all: the study measured nothing"

    # The trade-off: per P0, no margin, the best fixed margin, the bound at each confidence.
    trade = table_with(tabs, "Safety trade-off")
    for p0 in ("0.2", "0.3", "0.4"):
        rows = [r for r in trade if r["P0"] == p0]
        labels = [r["method"] for r in rows]
        assert labels[0] == "no margin (paper)" and labels[1].startswith("fixed margin"), labels
        assert labels[2:] == ["bound c = 0.9", "bound c = 0.95", "bound c = 0.99"], labels
        assert len({r["pairs"] for r in rows}) == 1  # every method on the same pairs
        for r in rows:
            pairs, planned = int(r["pairs"]), int(r["planned"])
            assert 0 <= planned <= pairs, r
            fr = [num(r[c]) for c in ("frac > P0", "frac > P0+0.02", "frac > P0+0.05")]
            if planned == 0:
                assert fr == [None, None, None], r
                continue
            assert 0.0 <= fr[2] <= fr[1] <= fr[0] <= 1.0, r  # type: ignore[operator]
            assert num(r["median expected outage time s"]) >= 0.0  # type: ignore[operator]
    assert re.search(r"bound at c = 0\.95: waypoints <= P0\+0\.02 >= 99%: (PASS|FAIL)", report)


@pytest.mark.federation
def test_no_process_left_behind(quick_run: dict[str, Any], leftover_processes: Any) -> None:
    assert leftover_processes(str(quick_run["out"])) == []


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--pairs", "0"], "--pairs"),
        (["--h-values", "1,x"], "--h-values"),
        (["--p0s", "0.3,1.5"], "--p0s"),
        (["--sweep-engine", "ray"], "--sweep-engine"),
        (["--confidences", "0.95,1.2"], "--confidences"),
        (["--margin-grid", "0.02,0.5"], "--margin-grid"),
    ],
)
def test_bad_flags_are_clear_errors(tmp_path: Path, flags: list[str], needle: str) -> None:
    res = _uavfl(["reproduce", "--quick", "--out", str(tmp_path / "o"), *flags], timeout=120.0)
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()  # nothing written before the input was checked


def test_refuses_a_folder_that_holds_runs(tmp_path: Path) -> None:
    (tmp_path / "o" / "runs" / "fl-main").mkdir(parents=True)
    res = _uavfl(["reproduce", "--quick", "--out", str(tmp_path / "o")], timeout=120.0)
    assert res.returncode == 2 and "already holds training runs" in res.stderr
    assert not (tmp_path / "o" / "report.md").exists()
