"""Driving the `flwr` CLI: a private FLWR_HOME, a small app bundle, run / status / stop."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from uavfl.common.procenv import flower_env
from uavfl.common.runconfig import RunSettings

CONNECTION = "uavfl"

_SHIM_SERVER = (
    '"""uavfl ServerApp, imported from the installed package."""\n'
    "from server.app import app as _app\n\napp = _app\n"
)
_SHIM_CLIENT = (
    '"""uavfl ClientApp, imported from the installed package."""\n'
    "from client.app import app as _app\n\napp = _app\n"
)


def flwr_bin() -> str:
    """The `flwr` executable next to this interpreter (works in a venv that is not on PATH)."""
    local = Path(sys.executable).with_name("flwr")
    return str(local) if local.exists() else (shutil.which("flwr") or "flwr")


def write_app_dir(folder: Path, settings: RunSettings) -> Path:
    """A minimal Flower app: the FAB holds two import shims, not the whole source tree.

    Every UAV machine and the SuperLink already have uavfl installed (they run its worker and
    ServerApp), so shipping only shims keeps the FAB a few kB and the per-message unpack cheap.
    """
    folder.mkdir(parents=True, exist_ok=True)
    pkg = folder / "uavfl_fab"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text('"""uavfl Flower app bundle."""\n')
    (pkg / "server_app.py").write_text(_SHIM_SERVER)
    (pkg / "client_app.py").write_text(_SHIM_CLIENT)
    version = metadata.version("uavfl")
    lines = [
        "[build-system]",
        'requires = ["hatchling"]',
        'build-backend = "hatchling.build"',
        "",
        "[project]",
        'name = "uavfl-fab"',
        f'version = "{version}"',
        "dependencies = []",
        "",
        "[tool.hatch.build.targets.wheel]",
        'packages = ["uavfl_fab"]',
        "",
        "[tool.flwr.app]",
        'publisher = "uavfl"',
        "",
        "[tool.flwr.app.components]",
        'serverapp = "uavfl_fab.server_app:app"',
        'clientapp = "uavfl_fab.client_app:app"',
        "",
        "[tool.flwr.app.config]",
    ]
    lines += [f"{k} = {_toml_value(v)}" for k, v in settings.to_run_config().items()]
    (folder / "pyproject.toml").write_text("\n".join(lines) + "\n")
    return folder


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return json.dumps(str(v))


@dataclass
class FlwrHome:
    """A private FLWR_HOME with one connection to our SuperLink."""

    path: Path
    address: str
    insecure: bool = True
    root_certificates: str | None = None
    num_supernodes: int | None = None  # simulation runtime only

    def write(self) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        lines = [
            "[superlink]",
            f'default = "{CONNECTION}"',
            "",
            f"[superlink.{CONNECTION}]",
            f'address = "{self.address}"',
        ]
        if self.insecure:
            lines.append("insecure = true")
        if self.root_certificates:
            lines.append(f'root-certificates = "{self.root_certificates}"')
        if self.num_supernodes is not None:
            # One CPU per ClientApp: Ray runs as many actors as there are cores (2 here) instead
            # of Flower's default of 2 CPUs per ClientApp, which serialises all UAVs on 2 cores.
            lines += [
                f"options.num-supernodes = {self.num_supernodes}",
                'options.backend.name = "ray"',
                "options.backend.client-resources.num-cpus = 1",
                "options.backend.client-resources.num-gpus = 0.0",
            ]
        (self.path / "config.toml").write_text("\n".join(lines) + "\n")
        tomllib.loads((self.path / "config.toml").read_text())  # fail here, not in flwr

    def env(self) -> dict[str, str]:
        return flower_env(FLWR_HOME=str(self.path))

    def cli(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [flwr_bin(), *args], env=self.env(), capture_output=True, text=True, timeout=timeout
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
            timeout=120.0,
        )
        try:
            data = json.loads(res.stdout[res.stdout.index("{") :])
        except ValueError:
            data = {}
        if res.returncode != 0 or "run-id" not in data:
            detail = (res.stdout + res.stderr).strip()[-2000:]
            raise RuntimeError(f"`flwr run` failed (exit {res.returncode}): {detail}")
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
        res = self.cli("log", str(run_id), CONNECTION, "--show", timeout=30.0)
        return res.stdout + res.stderr

    def stop(self, run_id: int) -> None:
        self.cli("stop", str(run_id), CONNECTION, timeout=30.0)
