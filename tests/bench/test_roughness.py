"""bench.roughness: its two oracles on the paper's smooth world, run as a user runs it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_both_oracles_are_near_exact_on_the_smooth_world(tmp_path: Path) -> None:
    out = tmp_path / "roughness.txt"
    args = ["--worlds", "paper-18", "--grid", "6", "--places", "300000", "--out", str(out)]
    subprocess.run(
        [sys.executable, "-m", "bench.roughness", *args],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=300,
    )
    text = out.read_text()
    assert text.startswith("# $ python -m bench.roughness")
    row = next(line for line in text.splitlines() if line.startswith("| paper-18"))
    cells = [float(c) for c in row.strip("|").split("|")[1:]]
    assert len(cells) == 12  # |dP| at 6 radii, the oracle and the gain oracle at 3 bandwidths
    dp, oracle, gain = cells[:6], cells[6:9], cells[9:]
    # free space is smooth: interpolating the exact outage, or every cell's exact gain, from
    # places ~18 m apart is nearly exact; the outage moves more over 50 m than over 1 m
    assert "gain oracle MAE h = 5 m" in text
    assert max(oracle[1:]) < 0.005 and max(gain[1:]) < 0.005  # h = 10 and 25 m
    assert dp[0] < dp[-1] < 0.05
