"""Every benchmark's output starts with its command, commit and load (bench/report.py)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from bench import report

REPO = Path(__file__).resolve().parents[2]


def test_header_names_the_command_the_commit_and_the_load() -> None:
    text = report.header(["--rounds", "2", "--out", "a b.txt"], module="bench.x")
    lines = text.splitlines()
    assert lines[0] == "# $ python -m bench.x --rounds 2 --out 'a b.txt'"
    head = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert re.fullmatch(rf"# commit {head}( \(dirty\))?", lines[1])
    assert re.fullmatch(r"# \d{4}-\d\d-\d\d \d\d:\d\d UTC, load average [\d.]+ [\d.]+ [\d.]+ on "
                        r"\d+ cores", lines[2])  # fmt: skip


def test_out_file_holds_the_header_the_output_and_the_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.txt"
    report.start(str(out), ["--out", str(out)], module="bench.outer")
    print("outer table")
    report.start(None, ["--inner"], module="bench.inner")  # a benchmark run by another
    print("inner table")
    report.finish()  # the inner one's end leaves the file open
    print("after inner")
    report.finish()
    report.finish()  # idempotent
    print("not in the file")
    text = out.read_text()
    assert text.startswith(f"# $ python -m bench.outer --out {out}\n# commit ")
    assert "outer table\n# $ python -m bench.inner --inner\n" in text
    assert "inner table\nafter inner\n# done " in text
    assert "not in the file" not in text
    assert "outer table" in capsys.readouterr().out  # the terminal got it too
