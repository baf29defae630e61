"""The user's guide stays a guide: README.md is short, every relative link in it and in docs/
points at a file (and, with #anchor, a heading) that exists, and docs/bench/ holds only
benchmark outputs, each starting with the command that wrote it (no hand-kept measurements)."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_README_LINES = 320
# [text](target) and ![alt](target); the target ends at the first space or ")"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def documents() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def anchors(doc: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to dashes."""
    text = FENCE.sub("", doc.read_text())
    out = set()
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


def _shown(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def broken_links(doc: Path) -> list[str]:
    text = FENCE.sub("", doc.read_text())
    bad = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            bad.append(f"{target}: no file {_shown(dest)}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {_shown(dest)}")
    return bad


def test_every_relative_link_in_readme_and_docs_resolves() -> None:
    bad = {_shown(d): b for d in documents() if (b := broken_links(d))}
    assert bad == {}


def test_the_check_finds_a_broken_link_and_a_broken_anchor(tmp_path: Path) -> None:
    (tmp_path / "there.md").write_text("# A heading, here\n")
    doc = tmp_path / "doc.md"
    doc.write_text(
        "[ok](there.md) [ok](there.md#a-heading-here) [web](https://example.org/x)\n"
        "[gone](missing.md) [no anchor](there.md#elsewhere)\n"
        "```\n[in code](not-checked.md)\n```\n"
    )
    assert [b.split(":")[0] for b in broken_links(doc)] == ["missing.md", "there.md#elsewhere"]


def test_the_readme_is_a_short_guide() -> None:
    lines = (REPO / "README.md").read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, len(lines)
    # the test command CI runs is the README's, byte for byte (.ci/run)
    assert ".venv/bin/python -m pytest" in (REPO / "README.md").read_text()
    assert "\n.venv/bin/python -m pytest\n" in (REPO / ".ci" / "run").read_text()


BENCH = REPO / "docs" / "bench"
# bench/report.py's header: the command (that wrote this very file), the commit, the load
HEADER = (
    re.compile(r"^# \$ python -m bench\.\w+ .*--out (\S+)"),
    re.compile(r"^# commit [0-9a-f]{7,40}( \(dirty\))?$"),
    re.compile(r"^# \d{4}-\d\d-\d\d \d\d:\d\d UTC, load average [\d. ]+ on \d+ cores$"),
)


def bench_problems(folder: Path, repo: Path) -> list[str]:
    """What makes a file in docs/bench/ not a benchmark's output: a .txt without the header of
    the command that wrote it there, or any .md besides README.md (a hand-kept page)."""
    bad = []
    for md in sorted(folder.glob("*.md")):
        if md.name != "README.md":
            bad.append(f"{md.name}: hand-kept; make it a benchmark's --out file, or remove it")
    for txt in sorted(folder.glob("*.txt")):
        lines = txt.read_text().splitlines()[:3]
        hit = [h.match(line) for h, line in zip(HEADER, lines, strict=False)]
        if len(lines) < 3 or not all(hit):
            bad.append(f"{txt.name}: no `# $ python -m bench.NAME ... --out FILE` header")
        elif hit[0] is not None and (repo / hit[0].group(1)).resolve() != txt.resolve():
            bad.append(f"{txt.name}: its command writes {hit[0].group(1)}, not this file")
    return bad


def test_every_bench_output_names_the_command_that_wrote_it() -> None:
    assert bench_problems(BENCH, REPO) == []


def test_the_bench_check_finds_hand_kept_files(tmp_path: Path) -> None:
    d = tmp_path / "docs" / "bench"
    d.mkdir(parents=True)
    head = "# commit 1a2b3c4\n# 2026-12-24 07:40 UTC, load average 1.00 2.00 3.00 on 2 cores\n"
    (d / "README.md").write_text("# Benchmark outputs\n")
    (d / "ok.txt").write_text(f"# $ python -m bench.x --out docs/bench/ok.txt\n{head}1 2\n")
    (d / "moved.txt").write_text(f"# $ python -m bench.x --out docs/bench/ok.txt\n{head}")
    (d / "typed.txt").write_text("| run | s |\n| a | 1.0 |\n")
    (d / "history.md").write_text("measured on a quiet evening: 95 s\n")
    assert [b.split(":")[0] for b in bench_problems(d, tmp_path)] == [
        "history.md",
        "moved.txt",
        "typed.txt",
    ]
