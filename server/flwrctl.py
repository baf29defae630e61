"""Driving the `flwr` CLI: a private FLWR_HOME, a small app bundle, run / status / stop."""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import tomli_w

from uavfl.common.errors import FlowerCommandError
from uavfl.common.flower import flower_bin, flower_env
from uavfl.common.runconfig import RunSettings

CONNECTION = "uavfl"

# The FAB's two modules: each imports one app from the installed uavfl package.
_SHIMS = {
    "server_app.py": ("ServerApp", "uavfl.server.app"),
    "client_app.py": ("ClientApp", "uavfl.client.app"),
}


def write_app_dir(folder: Path, settings: RunSettings) -> Path:
    """A minimal Flower app: the FAB holds two import shims, not the whole source tree.

    Every UAV machine and the SuperLink already have uavfl installed (they run its worker and
    ServerApp), so shipping only shims keeps the FAB a few kB and the per-message unpack cheap.
    The run-config table is the run's settings (Flower accepts only keys declared there).
    """
    folder.mkdir(parents=True, exist_ok=True)
    pkg = folder / "uavfl_fab"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text('"""uavfl Flower app bundle."""\n')
    for name, (kind, module) in _SHIMS.items():
        (pkg / name).write_text(
            f'"""uavfl {kind}, imported from the installed package."""\n'
            f"from {module} import app as _app\n\napp = _app\n"
        )
    project: dict[str, Any] = {
        "build-system": {"requires": ["hatchling"], "build-backend": "hatchling.build"},
        "project": {
            "name": "uavfl-fab",
            "version": metadata.version("uavfl"),
            "description": "uavfl's Flower app bundle: import shims into the installed uavfl",
            "license": "Apache-2.0",
            "dependencies": [],
        },
        "tool": {
            "hatch": {"build": {"targets": {"wheel": {"packages": ["uavfl_fab"]}}}},
            "flwr": {
                "app": {
                    "publisher": "uavfl",
                    "components": {
                        "serverapp": "uavfl_fab.server_app:app",
                        "clientapp": "uavfl_fab.client_app:app",
                    },
                    "config": settings.to_run_config(),
                }
            },
        },
    }
    (folder / "pyproject.toml").write_text(tomli_w.dumps(project))
    return folder


def flwr_said(text: str) -> str:
    """The gist of what the `flwr` CLI printed: the message in its last error box, or its
    last line (rich draws errors in a box whose last line is only its border)."""
    lines = [ln.strip().strip("│").strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if any(c.isalnum() for c in ln)]
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("╭─ Error"):
            return " ".join(lines[i + 1 :])
    return lines[-1] if lines else ""


@dataclass
class FlwrHome:
    """A private FLWR_HOME with one connection to our SuperLink."""

    path: Path
    address: str
    insecure: bool = True
    root_certificates: str | None = None
    num_supernodes: int | None = None  # simulation runtime only
    cli_timeout_s: float = 60.0  # per `flwr` call (submit: twice this)
    cli_attempts: int = 3  # tries of a call that times out (not submit: it must not run twice)

    def write(self) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        conn: dict[str, Any] = {"address": self.address}
        if self.insecure:
            conn["insecure"] = True
        if self.root_certificates:
            # flwr accepts only an absolute path here; a relative one is the caller's folder.
            conn["root-certificates"] = str(Path(self.root_certificates).resolve())
        if self.num_supernodes is not None:
            # One CPU per ClientApp: Ray runs as many actors as there are cores (2 here) instead
            # of Flower's default of 2 CPUs per ClientApp, which serialises all UAVs on 2 cores.
            conn["options"] = {
                "num-supernodes": self.num_supernodes,
                "backend": {
                    "name": "ray",
                    "client-resources": {"num-cpus": 1, "num-gpus": 0.0},
                },
            }
        doc = {"superlink": {"default": CONNECTION, CONNECTION: conn}}
        (self.path / "config.toml").write_text(tomli_w.dumps(doc))

    def env(self) -> dict[str, str]:
        return flower_env(FLWR_HOME=str(self.path))

    def cli(
        self, *args: str, timeout: float | None = None, retry: bool = True
    ) -> subprocess.CompletedProcess[str]:
        """Run `flwr ARGS`; a call that times out is tried again, up to `cli_attempts` in all.

        Under load (many UAV processes on 2 cores) one `flwr` call can take longer than its
        timeout. `retry=False` is for a call that must not run twice (`flwr run` submits a run).
        Raises FlowerCommandError (one line) once every attempt has timed out.
        """
        limit = self.cli_timeout_s if timeout is None else timeout
        attempts = self.cli_attempts if retry else 1
        for _ in range(attempts):
            try:
                return subprocess.run(
                    [flower_bin("flwr"), *args],
                    env=self.env(),
                    capture_output=True,
                    text=True,
                    timeout=limit,
                )
            except subprocess.TimeoutExpired:
                continue  # subprocess.run has killed and reaped the timed-out flwr process
        tries = f"{attempts} times" if attempts > 1 else "once"
        raise FlowerCommandError(
            f"`flwr {args[0] if args else ''}` did not answer within {limit:g} s ({tries}): "
            f"the SuperLink at {self.address} or this machine is overloaded or unreachable"
        )

    def submit(self, app_dir: Path, run_config: Path) -> int:
        """Submit a run; returns its run id at once."""
        res = self.cli(
            "run",
            str(app_dir),
            CONNECTION,
            "--run-config",
            str(run_config),
            "--format",
            "json",
            timeout=2 * self.cli_timeout_s,
            retry=False,
        )
        try:
            data = json.loads(res.stdout[res.stdout.index("{") :])
        except ValueError:
            data = {}
        if res.returncode != 0 or "run-id" not in data:
            said = str(data.get("error-message") or (res.stdout + res.stderr)).strip()
            last = flwr_said(said) or f"exit {res.returncode}"
            raise FlowerCommandError(
                f"could not submit the run to the SuperLink at {self.address}: {last[:200]} "
                "(check that it is up and the address, TLS and certificates are right)",
                detail=(res.stdout + res.stderr)[-3000:],
            )
        return int(data["run-id"])

    def status(self, run_id: int) -> str:
        """pending / starting / running / finished:completed|failed|stopped ('' if unknown)."""
        res = self.cli("ls", CONNECTION, "--run-id", str(run_id), "--format", "json")
        try:
            data = json.loads(res.stdout[res.stdout.index("{") :])
            return str(data["runs"][0]["status"])
        except (ValueError, KeyError, IndexError):
            return ""

    def log(self, run_id: int) -> str:
        res = self.cli("log", str(run_id), CONNECTION, "--show", timeout=self.cli_timeout_s / 2)
        return res.stdout + res.stderr

    def stop(self, run_id: int) -> None:
        self.cli("stop", str(run_id), CONNECTION, timeout=self.cli_timeout_s / 2)
