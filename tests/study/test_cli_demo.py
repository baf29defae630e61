"""`uavfl demo`'s planning service: stopped with the demo, also when the demo is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from uavfl.common.processes import CAN_DIE_WITH_PARENT
from uavfl.study.cli_demo import SERVICE_NICE


@pytest.mark.skipif(not CAN_DIE_WITH_PARENT, reason="needs Linux prctl(PR_SET_PDEATHSIG)")
def test_a_killed_demo_leaves_no_planning_service(tmp_path: Path, leftover_processes: Any) -> None:
    # A process that runs the demo's planning_service with a `meanwhile` (the training) that
    # never ends; SIGKILL skips every finally: the service must stop on its own.
    model = tmp_path / "never" / "demo_model.safetensors"
    script = textwrap.dedent(
        f"""
        import time
        from pathlib import Path
        from uavfl.study.cli_demo import planning_service

        def train():
            print("training", flush=True)
            time.sleep(600)

        with planning_service(Path({str(model)!r}), Path({str(tmp_path / "p.log")!r}), 60, train):
            pass
        """
    )
    demo = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)

    def service() -> list[tuple[int, bytes]]:  # `uavfl serve --model .../never/...`
        return [p for p in leftover_processes(str(model)) if p[0] != demo.pid]

    try:
        assert demo.stdout is not None and demo.stdout.readline().strip() == "training"
        deadline = time.monotonic() + 60
        while not service() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(service()) == 1, service()
        # niced in a session (so a scheduler autogroup) of its own: study/cli_demo.py SERVICE_NICE
        pid = service()[0][0]
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        assert int(stat[3]) == pid and int(stat[16]) == SERVICE_NICE  # session id, nice
        group = Path(f"/proc/{pid}/autogroup")
        if group.exists():
            assert group.read_text().split()[-1] == str(SERVICE_NICE), group.read_text()
        os.kill(demo.pid, signal.SIGKILL)
        demo.wait(timeout=10)
        deadline = time.monotonic() + 10
        while service() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert service() == []
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(timeout=10)
        for pid, _ in service():
            os.kill(pid, signal.SIGKILL)


def test_the_last_rounds_checkpoint_is_handed_to_the_service_once_and_no_other(
    tmp_path: Path,
) -> None:
    """serve_last_checkpoint: an earlier round's checkpoint is not served; the last round's is,
    byte for byte, as soon as it appears; then the watcher is done."""
    import threading

    from uavfl.common.model import build_model, get_weights
    from uavfl.common.modelfile import ModelMeta, save_model
    from uavfl.common.modelspec import ModelSpec
    from uavfl.server.output import PENDING_MODEL
    from uavfl.study.cli_demo import serve_last_checkpoint

    spec = ModelSpec()
    weights = get_weights(build_model(spec))
    pending, served = tmp_path / PENDING_MODEL, tmp_path / "demo_model.safetensors"

    def checkpoint(round_: int) -> None:
        meta = ModelMeta(round=round_, scenario_name="s", scenario_sha256="x", spec=spec)
        save_model(pending, weights, meta)

    stop = threading.Event()
    watcher = threading.Thread(target=serve_last_checkpoint, args=(tmp_path, served, 3, stop))
    checkpoint(2)
    watcher.start()
    try:
        time.sleep(1.0)  # five looks at round 2's checkpoint
        assert not served.exists()
        checkpoint(3)
        watcher.join(30.0)
        assert not watcher.is_alive()  # done once it has handed over the last round's
        assert served.read_bytes() == pending.read_bytes()
    finally:
        stop.set()
        watcher.join(5.0)
