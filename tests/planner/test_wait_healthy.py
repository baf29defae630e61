"""planner.remote.wait_healthy and wait_model: the loops that wait for a launched service."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uavfl.common.errors import UavflError
from uavfl.planner.remote import wait_healthy, wait_model
from uavfl.server.launcher import free_port

# A real HTTP server on 127.0.0.1 whose /healthz says 503 twice, then 200.
SERVER = """
import sys
from http.server import BaseHTTPRequestHandler, HTTPServer
calls = [0]
class H(BaseHTTPRequestHandler):
    def do_GET(self):
        calls[0] += 1
        ok = self.path == "/healthz" and calls[0] > 2
        self.send_response(200 if ok else 503)
        self.end_headers()
    def log_message(self, *a):
        pass
HTTPServer(("127.0.0.1", int(sys.argv[1])), H).serve_forever()
"""


def test_waits_through_503_until_200() -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(port)])
    try:
        took = wait_healthy(f"http://127.0.0.1:{port}", proc, timeout_s=60.0)
        assert 0.0 < took < 60.0 and proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_an_exited_service_and_a_timeout_are_one_clear_error(tmp_path: Path) -> None:
    log = tmp_path / "serve.log"
    log.write_text("first line\nTraceback: boom\n")
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    proc.wait(timeout=30)
    with pytest.raises(UavflError, match=r"(?s)exited with code 3 \(log: .*serve.log\)\n.*boom"):
        wait_healthy(f"http://127.0.0.1:{free_port()}", proc, 30.0, log, tail_chars=100)
    with pytest.raises(UavflError, match=r"no /healthz 200 from .* within 0.3 s$"):
        wait_healthy(f"http://127.0.0.1:{free_port()}", None, 0.3, poll_s=0.05)


def test_wait_model_stops_at_once_when_the_service_has_exited() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(4)"])
    proc.wait(timeout=30)
    with pytest.raises(UavflError, match=r"exited with code 4$"):
        wait_model(f"http://127.0.0.1:{free_port()}", "r0001-x", True, 60.0, proc=proc)
