"""`uavfl demo` end to end: its wall time, CPU time, MAE and seconds per round, from one run.

Runs `python -m uavfl demo --out DIR [DEMO ARGS]` as a child process (a fresh folder each time),
prints the demo's own timeline (each line carries its seconds since the demo started) and then a
summary: wall seconds, the CPU seconds of the demo and every process under it (sampled from
/proc every 0.5 s, as bench.fl_scale does: a process's last half second is missed), the final
MAE vs the 40 x 40 truth, and the per-round seconds from DIR/metrics.jsonl. Both cores are busy
from start to end, so the wall time follows the machine's load (in the header and last line).

    python -m bench.demo [--out docs/bench/demo.txt] [-- --rounds 5 ...]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench import report
from bench.fl_scale import sample
from uavfl.common.processes import descendants

REPO = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    report.add_out_option(ap)
    ap.add_argument("demo_args", nargs="*", help="arguments for `uavfl demo` (after --)")
    args = ap.parse_args(argv)
    report.start(args.out, argv)
    with tempfile.TemporaryDirectory(prefix="uavfl-bench-demo-") as tmp:
        out = Path(tmp) / "demo"
        cmd = [sys.executable, "-m", "uavfl", "demo", "--out", str(out), *args.demo_args]
        cpu: dict[int, float] = {}
        pss: dict[int, dict[str, int]] = {}
        kinds: dict[int, str] = {}
        stop = threading.Event()

        def sampler() -> None:
            while not stop.wait(0.5):
                sample(descendants(os.getpid()), cpu, pss, kinds)

        threading.Thread(target=sampler, daemon=True).start()
        t0 = time.monotonic()
        proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        assert proc.stdout is not None
        mae = None
        for line in proc.stdout:
            print("  " + line.rstrip(), flush=True)
            if "trained: MAE vs ground truth" in line:
                mae = float(line.split("ground truth")[1].split()[0])
        code = proc.wait()
        wall = time.monotonic() - t0
        stop.set()
        metrics = out / "metrics.jsonl"
        rows = [json.loads(x) for x in metrics.read_text().splitlines()] if metrics.exists() else []
    print(f"\nexit code {code}; wall {wall:.1f} s; CPU {sum(cpu.values()):.1f} s (the demo and "
          f"every process under it); MAE after {len(rows)} rounds: {mae}")  # fmt: skip
    by: dict[str, float] = {}
    for pid, k in kinds.items():
        by[k] = by.get(k, 0.0) + cpu.get(pid, 0.0)
    print("| process kind | CPU s |\n|---|---|")
    for k, v in sorted(by.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v:.1f} |")
    secs = [float(r["round_s"]) for r in rows if "round_s" in r]
    if secs:
        print(f"seconds per round: median {statistics.median(secs):.1f}, min {min(secs):.1f}, "
              f"max {max(secs):.1f}")  # fmt: skip
    report.finish()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
