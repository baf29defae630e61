"""Compose files validate with the real Docker Compose v2 binary and encode the intended stack."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "docker-compose.yml"
TLS = ROOT / "docker-compose.tls.yml"
# Every way the stack is meant to be brought up: each must validate on its own.
VARIANTS = {"plain": [BASE], "tls": [BASE, TLS]}


@dataclass(frozen=True)
class Compose:
    """How to run `docker compose` here: the command and the environment it needs."""

    cmd: list[str]
    env: dict[str, str]


@pytest.fixture(scope="module")
def compose(tmp_path_factory: pytest.TempPathFactory) -> Compose:
    """`docker compose` = the compose-go binary linked as a CLI plugin under a temp DOCKER_CONFIG.

    compose-go's `docker-compose` console wrapper always exits 0, so the binary itself is used.
    Without a `docker` CLI on PATH the same binary runs standalone.
    """
    import compose as compose_pkg  # PyPI compose-go (dev extra)

    binary = Path(compose_pkg.__file__).with_name("docker-compose")
    assert binary.is_file(), f"compose-go ships no binary at {binary}"
    docker = shutil.which("docker")
    if docker is None:
        return Compose([str(binary)], {})
    cfg = tmp_path_factory.mktemp("docker-config")
    (cfg / "cli-plugins").mkdir()
    (cfg / "cli-plugins" / "docker-compose").symlink_to(binary)
    return Compose([docker, "compose"], {"DOCKER_CONFIG": str(cfg)})


def run_compose(
    compose: Compose, files: list[Path], *args: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    cmd = [*compose.cmd, "--project-directory", str(ROOT)]
    for f in files:
        cmd += ["-f", str(f)]
    # Only our own settings: none of the caller's UAVFL_/COMPOSE_ variables, and no engine
    # (`config` needs none, so never talk to one).
    full_env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("UAVFL_", "COMPOSE_")) and k != "DOCKER_HOST"
    }
    full_env.update(compose.env)
    full_env.update(env or {})
    return subprocess.run(
        [*cmd, *args], capture_output=True, text=True, timeout=60, env=full_env, cwd=ROOT
    )


def model(compose: Compose, variant: str, *extra: str) -> dict:
    res = run_compose(compose, VARIANTS[variant], *extra, "config", "--format", "json")
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_config_quiet_validates(compose: Compose, variant: str) -> None:
    res = run_compose(compose, VARIANTS[variant], "config", "-q")
    assert res.returncode == 0, res.stderr
    assert res.stdout == ""


def test_validation_rejects_broken_files(compose: Compose, tmp_path: Path) -> None:
    """The check can fail: an unknown key and an undefined depends_on target are rejected."""
    text = BASE.read_text()
    bad_key = tmp_path / "bad-key.yml"
    bad_key.write_text(text.replace("stop_grace_period: 30s", "stop_grace_perid: 30s", 1))
    res = run_compose(compose, [bad_key], "config", "-q")
    assert res.returncode != 0
    assert "stop_grace_perid" in res.stderr
    bad_dep = tmp_path / "bad-dep.yml"
    bad_dep.write_text(
        text.replace("uav-2: {condition: service_healthy}", "uav-9: {condition: service_healthy}")
    )
    res = run_compose(compose, [bad_dep], "config", "-q")
    assert res.returncode != 0
    assert "uav-9" in res.stderr


def _uavs(services: dict) -> list[str]:
    return sorted((n for n in services if re.fullmatch(r"uav-\d+", n)), key=lambda n: int(n[4:]))


def _flag(command: list[str], flag: str) -> str:
    assert flag in command, f"{flag} missing from {command}"
    return command[command.index(flag) + 1]


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_fleet_is_consistent(compose: Compose, variant: str) -> None:
    """uav-0..N-1 each have their own id, seed and data volume; N agrees everywhere."""
    services = model(compose, variant)["services"]
    uavs = _uavs(services)
    n = len(uavs)
    assert n >= 2
    assert uavs == [f"uav-{k}" for k in range(n)]
    data_volumes = set()
    for k, name in enumerate(uavs):
        cmd = services[name]["command"]
        assert cmd[:2] == ["uavfl", "node"]
        assert _flag(cmd, "--uav-id") == str(k)
        assert _flag(cmd, "--num-uavs") == str(n)
        assert _flag(cmd, "--superlink") == "superlink:8000"
        (data,) = [v for v in services[name]["volumes"] if v["target"] == "/data"]
        assert data["type"] == "volume"
        data_volumes.add(data["source"])
    assert len(data_volumes) == n, "every UAV needs its own data volume"
    seeds = {_flag(services[u]["command"], "--seed") for u in uavs}
    assert len(seeds) == n, "UAVs must not share a seed"
    submit = services["submit"]["command"]
    assert submit[:2] == ["uavfl", "submit"]
    assert _flag(submit, "--uavs") == str(n)
    assert set(services["submit"]["depends_on"]) == {"superlink", *uavs}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_startup_order_and_healthchecks(compose: Compose, variant: str) -> None:
    services = model(compose, variant)["services"]
    for name in ["superlink", "planner", *_uavs(services)]:
        test = services[name]["healthcheck"]["test"]
        assert test[0] == "CMD-SHELL" and len(test) == 2, f"{name}: podman needs CMD-SHELL strings"
    for name in _uavs(services):
        dep = services[name]["depends_on"]
        assert dep["superlink"]["condition"] == "service_healthy"
    for name, dep in services["submit"]["depends_on"].items():
        assert dep["condition"] == "service_healthy", name
    assert services["submit"]["restart"] == "no"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_state_output_and_port(compose: Compose, variant: str) -> None:
    services = model(compose, variant, "--profile", "auth-check")["services"]
    sl = services["superlink"]
    assert _flag(sl["command"], "--database") == "/state/superlink.db"
    assert "--disable-runtime-dependency-installation" in sl["command"]
    mounts = {v["target"]: v for v in sl["volumes"]}
    assert mounts["/state"]["type"] == "volume"
    # the ServerApp runs inside the SuperLink container and writes the output folder there
    assert mounts["/runs"]["source"] == "runs"
    assert _flag(services["submit"]["command"], "--out").startswith("/runs/")
    planner = services["planner"]
    assert _flag(planner["command"], "--model") == _flag(services["submit"]["command"], "--out")
    (runs,) = [v for v in planner["volumes"] if v["target"] == "/runs"]
    assert runs["source"] == "runs" and runs["read_only"] is True
    (port,) = planner["ports"]
    assert port["host_ip"] == "127.0.0.1" and port["target"] == 8080


def test_planner_port_and_rounds_from_environment(compose: Compose) -> None:
    env = {"UAVFL_PLANNER_PORT": "18123", "UAVFL_ROUNDS": "7", "UAVFL_BASE_IMAGE": "localhost/b:1"}
    res = run_compose(compose, [BASE], "config", "--format", "json", env=env)
    assert res.returncode == 0, res.stderr
    services = json.loads(res.stdout)["services"]
    assert services["planner"]["ports"][0]["published"] == "18123"
    assert _flag(services["submit"]["command"], "--rounds") == "7"
    assert services["superlink"]["build"]["args"]["BASE_IMAGE"] == "localhost/b:1"


def test_default_base_image_is_python_slim(compose: Compose) -> None:
    services = model(compose, "plain")["services"]
    assert services["superlink"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert "ARG BASE_IMAGE=python:3.11-slim" in dockerfile
    assert "--no-index" in dockerfile


def test_plain_mode_is_insecure_tls_mode_is_not(compose: Compose) -> None:
    plain = model(compose, "plain")["services"]
    assert "--insecure" in plain["superlink"]["command"]
    assert "--root-certificates" not in plain["submit"]["command"]  # no CA: insecure
    assert all("--root-certificates" not in plain[u]["command"] for u in _uavs(plain))
    tls = model(compose, "tls", "--profile", "auth-check")["services"]
    sl = tls["superlink"]["command"]
    assert "--insecure" not in sl and "--enable-supernode-auth" in sl
    for flag in ("--ssl-ca-certfile", "--ssl-certfile", "--ssl-keyfile"):
        assert _flag(sl, flag).startswith("/run/uavfl/certs/")
    assert "--insecure" not in tls["submit"]["command"]
    assert _flag(tls["submit"]["command"], "--root-certificates") == "/run/uavfl/certs/ca.crt"


def test_tls_keys_registered_and_private(compose: Compose) -> None:
    """Every UAV's key is registered before it connects; each container mounts only its own key."""
    services = model(compose, "tls", "--profile", "auth-check")["services"]
    uavs = _uavs(services)
    reg = services["register"]["command"]
    registered = [reg[i + 1] for i, a in enumerate(reg) if a == "--register-key"]
    assert registered == [f"/run/uavfl/certs/uav-{k}.pub" for k in range(len(uavs))]
    for k, name in enumerate(uavs):
        svc = services[name]
        assert _flag(svc["command"], "--auth-supernode-private-key") == (
            f"/run/uavfl/certs/uav-{k}.key"
        )
        assert svc["depends_on"]["register"]["condition"] == "service_completed_successfully"
        keys = [v for v in svc["volumes"] if v["target"].endswith(".key")]
        assert [Path(v["target"]).name for v in keys] == [f"uav-{k}.key"]
        assert all(v["read_only"] for v in svc["volumes"] if v["type"] == "bind")
    rogue = services["uav-unregistered"]
    assert rogue["profiles"] == ["auth-check"]
    key = _flag(rogue["command"], "--auth-supernode-private-key")
    assert Path(key).stem not in {Path(r).stem for r in registered}
    # The SuperLink's certificate key is shared only with the planner, which serves HTTPS with the
    # same certificate (scripts/make-certs: names superlink, localhost, 127.0.0.1).
    for name, svc in services.items():
        if name not in ("superlink", "planner"):
            assert not any(v["target"].endswith("server.key") for v in svc.get("volumes", []))


def test_planner_uses_tls_and_an_api_key_in_the_tls_overlay(compose: Compose) -> None:
    plain = model(compose, "plain")["services"]["planner"]
    for flag in ("--ssl-certfile", "--ssl-keyfile", "--api-key-file"):
        assert flag not in plain["command"]  # plain: bound to 127.0.0.1 on the host only
    tls = model(compose, "tls")["services"]["planner"]
    cmd = tls["command"]
    assert _flag(cmd, "--ssl-certfile") == "/run/uavfl/certs/server.pem"
    assert _flag(cmd, "--ssl-keyfile") == "/run/uavfl/certs/server.key"
    assert _flag(cmd, "--api-key-file") == "/run/uavfl/certs/planner-api-key"
    mounts = {v["target"]: v for v in tls["volumes"]}
    for name in ("server.pem", "server.key", "planner-api-key", "ca.crt"):
        m = mounts[f"/certs-src/{name}"]
        assert m["type"] == "bind" and m["read_only"] is True, m
    assert mounts["/runs"]["read_only"] is True  # the base file's volume survives the overlay
    (port,) = tls["ports"]
    assert port["host_ip"] == "127.0.0.1" and port["target"] == 8080
    health = tls["healthcheck"]["test"][1]
    assert "https://127.0.0.1:8080/healthz" in health and "/run/uavfl/certs/ca.crt" in health
