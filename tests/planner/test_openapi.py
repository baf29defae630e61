"""The OpenAPI document tells the truth: schemathesis, every check (positive and negative data,
coverage and fuzzing phases), against a real `uavfl serve`, bounded for CI (about 30 s here;
scripts/schemathesis runs the long version)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from tests.planner.plannertest_support import REPO, TrainedModels, run_server

EXAMPLES = 15  # per operation and phase, over the 7 operations


def test_schemathesis_finds_nothing(trained: TrainedModels, tmp_path: Path) -> None:
    st = Path(sys.executable).with_name("st")
    assert st.is_file(), "schemathesis missing: pip install -e '.[dev]'"
    folder = tmp_path / "OUT"
    folder.mkdir()
    shutil.copyfile(trained.round1, folder / "global_model.safetensors")
    # Short budgets: many generated plans are random pairs that are searched, then refused.
    env = {"UAVFL_DEFAULT_BUDGET_S": "0.2", "UAVFL_MAX_BUDGET_S": "0.5"}
    with run_server(folder, tmp_path / "serve.log", env_extra=env) as srv:
        cmd = [str(st), "run", f"{srv.base}/openapi.json", "--checks", "all"]
        cmd += ["-n", str(EXAMPLES), "--workers", "2", "--seed", "1", "--no-color"]
        cmd += ["--request-timeout", "30"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=REPO)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0 and "No issues found" in out, out[-6000:]
        assert "Traceback" not in srv.log.read_text(), srv.log_tail()
