"""Markdown cells and tables for the study's report and benches."""

from __future__ import annotations

import math
from collections.abc import Sequence


def fmt(x: float | None, nd: int = 4) -> str:
    """A number with nd decimals; 'n/a' for None, NaN and infinities."""
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
