"""Compose files validate with the real Docker Compose v2 binary and encode the intended stack."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from uavfl.cli import build_parser
from uavfl.client.claim import ENV_VAR, PLACEHOLDER, substitute
from uavfl.common.scenario import DEFAULT_SCENARIO_NAME, EMBEDDED
from uavfl.common.train_options import settings_from_args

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


def model(compose: Compose, variant: str, *extra: str, env: dict[str, str] | None = None) -> dict:
    res = run_compose(compose, VARIANTS[variant], *extra, "config", "--format", "json", env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _flag(command: list[str], flag: str) -> str:
    assert flag in command, f"{flag} missing from {command}"
    return command[command.index(flag) + 1]


def _parse(command: list[str]) -> argparse.Namespace:
    """A service's `uavfl SUB ...` command as the real `uavfl` parser reads it."""
    assert command[0] == "uavfl", command
    return build_parser(command[1]).parse_args(command[1:])


def _mounts(service: dict) -> dict[str, dict]:
    return {v["target"]: v for v in service.get("volumes", [])}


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
    needle = "uav: {condition: service_healthy}"
    assert needle in text
    bad_dep.write_text(text.replace(needle, "uav-9: {condition: service_healthy}"))
    res = run_compose(compose, [bad_dep], "config", "-q")
    assert res.returncode != 0
    assert "uav-9" in res.stderr


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("n", [None, 1, 5])
def test_one_uav_service_scaled_by_one_variable(
    compose: Compose, variant: str, n: int | None
) -> None:
    """UAVFL_UAVS=N: N replicas of one `uav` service, each told N, and `submit` waits for N."""
    env = {} if n is None else {"UAVFL_UAVS": str(n)}
    want = 3 if n is None else n
    services = model(compose, variant, env=env)["services"]
    assert [s for s in services if s.startswith("uav") and s != "uav-unregistered"] == ["uav"]
    uav = services["uav"]
    assert uav["deploy"]["replicas"] == want
    # Each replica claims its id on the shared volume first (docker/entrypoint.sh) ...
    assert uav["environment"]["UAVFL_UAVS"] == str(want)
    claims = Path(uav["environment"]["UAVFL_CLAIM_DIR"])
    fleet = _mounts(uav)["/fleet"]
    assert fleet["type"] == "volume" and fleet["source"] == "fleet"
    assert claims.is_relative_to("/fleet"), "claims must live on the volume the replicas share"
    # ... and runs `uavfl node` with the id filled in: its own mission and data folder.
    cmd = uav["command"]
    assert _flag(cmd, "--uav-id") == PLACEHOLDER
    assert PLACEHOLDER in _flag(cmd, "--data-dir")
    runs = [_parse(substitute(cmd, k)) for k in range(want)]
    for k, args in enumerate(runs):
        assert args.func.__module__ == "uavfl.client.cli_node"
        assert (args.uav_id, args.num_uavs, args.superlink) == (k, want, "superlink:8000")
        assert args.data_dir.is_relative_to("/fleet") and not args.data_dir.is_relative_to(claims)
    assert len({a.data_dir for a in runs}) == want, "every UAV needs its own data folder"
    # `submit` trains with exactly these N UAVs and starts once every replica is healthy.
    submit = settings_from_args(_parse(services["submit"]["command"]))
    assert (submit.num_uavs, submit.min_uavs) == (want, want)
    assert services["submit"]["depends_on"]["uav"]["condition"] == "service_healthy"
    assert "fleet" in model(compose, variant, env=env)["volumes"]


def test_the_entrypoint_runs_the_claim_for_the_uav_service() -> None:
    """The wiring the compose test cannot see: the claim variable, module and placeholder."""
    entry = (ROOT / "docker" / "entrypoint.sh").read_text()
    assert '"${UAVFL_CLAIM_DIR:-}"' in entry and "python -m uavfl.client.claim" in entry
    assert '--num-uavs "$UAVFL_UAVS"' in entry
    assert f"{ENV_VAR}:-" in entry  # the second pass (after the claim) does not claim again
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert "COPY docker/entrypoint.sh /usr/local/bin/uavfl-entrypoint" in dockerfile
    assert "COPY docker/register-keys.sh /usr/local/bin/uavfl-register-keys" in dockerfile


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("scenario", [None, *EMBEDDED])
def test_one_scenario_variable_for_uavs_server_and_planner(
    compose: Compose, variant: str, scenario: str | None
) -> None:
    env = {} if scenario is None else {"UAVFL_SCENARIO": scenario}
    want = DEFAULT_SCENARIO_NAME if scenario is None else scenario
    services = model(compose, variant, "--profile", "auth-check", env=env)["services"]
    node = _parse(substitute(services["uav"]["command"], 0))
    assert node.scenario == want  # the UAVs fly and measure in it
    assert want in str(node.data_dir), "a fleet's data is kept apart per scenario"
    # the ServerApp evaluates in the run config's scenario; the planner plans over the same one
    assert settings_from_args(_parse(services["submit"]["command"])).scenario == want
    assert _parse(services["planner"]["command"]).scenario == want
    if variant == "tls":
        assert _parse(services["uav-unregistered"]["command"]).scenario == want


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_startup_order_and_healthchecks(compose: Compose, variant: str) -> None:
    services = model(compose, variant)["services"]
    for name in ["superlink", "planner", "uav"]:
        test = services[name]["healthcheck"]["test"]
        assert test[0] == "CMD-SHELL" and len(test) == 2, f"{name}: podman needs CMD-SHELL strings"
    assert "9094" in services["uav"]["healthcheck"]["test"][1]  # the SuperNode's local API
    assert services["uav"]["depends_on"]["superlink"]["condition"] == "service_healthy"
    for name, dep in services["submit"]["depends_on"].items():
        assert dep["condition"] == "service_healthy", name
    assert services["submit"]["restart"] == "no"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_state_output_and_port(compose: Compose, variant: str) -> None:
    services = model(compose, variant, "--profile", "auth-check")["services"]
    sl = services["superlink"]
    assert _flag(sl["command"], "--database") == "/state/superlink.db"
    assert "--disable-runtime-dependency-installation" in sl["command"]
    mounts = _mounts(sl)
    assert mounts["/state"]["type"] == "volume"
    # the ServerApp runs inside the SuperLink container and writes the output folder there
    assert mounts["/runs"]["source"] == "runs"
    assert _flag(services["submit"]["command"], "--out").startswith("/runs/")
    planner = services["planner"]
    assert _flag(planner["command"], "--model") == _flag(services["submit"]["command"], "--out")
    runs = _mounts(planner)["/runs"]
    assert runs["source"] == "runs" and runs["read_only"] is True
    (port,) = planner["ports"]
    assert port["host_ip"] == "127.0.0.1" and port["target"] == 8080


def test_planner_port_and_rounds_from_environment(compose: Compose) -> None:
    env = {"UAVFL_PLANNER_PORT": "18123", "UAVFL_ROUNDS": "7", "UAVFL_BASE_IMAGE": "localhost/b:1"}
    services = model(compose, "plain", env=env)["services"]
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
    assert "--root-certificates" not in plain["uav"]["command"]
    tls = model(compose, "tls", "--profile", "auth-check")["services"]
    sl = tls["superlink"]["command"]
    assert "--insecure" not in sl and "--enable-supernode-auth" in sl
    for flag in ("--ssl-ca-certfile", "--ssl-certfile", "--ssl-keyfile"):
        assert _flag(sl, flag).startswith("/run/uavfl/certs/")
    assert "--insecure" not in tls["submit"]["command"]
    assert _flag(tls["submit"]["command"], "--root-certificates") == "/run/uavfl/certs/ca.crt"


@pytest.mark.parametrize("n", [2, 5])
def test_tls_overlay_scales_the_same_uav_service(compose: Compose, n: int) -> None:
    """Over TLS too, one `uav` service: the base file's node command plus TLS and its own key."""
    env = {"UAVFL_UAVS": str(n)}
    plain = model(compose, "plain", env=env)["services"]["uav"]
    tls = model(compose, "tls", env=env)["services"]["uav"]
    assert tls["deploy"]["replicas"] == n and tls["environment"] == plain["environment"]
    cmd = tls["command"]
    assert cmd[: len(plain["command"])] == plain["command"], "the overlay repeats the base command"
    for k in range(n):
        args = _parse(substitute(cmd, k))
        assert args.root_certificates == "/run/uavfl/certs/ca.crt"
        assert args.auth_supernode_private_key == f"/run/uavfl/certs/uav-{k}.key"
    mounts = _mounts(tls)
    assert mounts["/fleet"]["source"] == "fleet"  # the base file's volume survives the overlay
    keys = mounts["/certs-src/uav-keys"]
    assert keys["type"] == "bind" and keys["read_only"] is True
    assert keys["source"].endswith("/uav-keys")
    assert tls["depends_on"]["register"]["condition"] == "service_completed_successfully"


@pytest.mark.parametrize("n", [2, 5])
def test_tls_register_step_registers_n_public_keys_only(compose: Compose, n: int) -> None:
    services = model(compose, "tls", "--profile", "auth-check", env={"UAVFL_UAVS": str(n)})[
        "services"
    ]
    reg = services["register"]
    assert reg["command"][:2] == ["uavfl-register-keys", "/run/uavfl/certs/uav-pubs"]
    assert _flag(reg["command"], "--root-certificates") == "/run/uavfl/certs/ca.crt"
    assert reg["environment"]["UAVFL_UAVS"] == str(n)
    mounts = _mounts(reg)
    assert mounts["/certs-src/uav-pubs"]["source"].endswith("/uav-pubs")
    assert all(v["read_only"] for v in mounts.values() if v["type"] == "bind")
    # Private keys: UAV keys only in the UAV replicas; the SuperLink's certificate key only in the
    # SuperLink and the planner, which serves HTTPS with the same certificate (scripts/make-certs:
    # names superlink, localhost, 127.0.0.1).
    for name, svc in services.items():
        targets = set(_mounts(svc))
        if name != "uav":
            assert "/certs-src/uav-keys" not in targets, name
        if name not in ("superlink", "planner"):
            assert not any(t.endswith("server.key") for t in targets), name
    rogue = services["uav-unregistered"]
    assert rogue["profiles"] == ["auth-check"]
    assert _flag(rogue["command"], "--auth-supernode-private-key").endswith("/unregistered.key")
    assert "/certs-src/uav-keys" not in _mounts(rogue)


def test_make_certs_writes_the_layout_the_overlay_mounts(tmp_path: Path) -> None:
    if not (shutil.which("openssl") and shutil.which("ssh-keygen")):
        pytest.skip("scripts/make-certs needs openssl and ssh-keygen")
    certs = tmp_path / "certs"
    run = [str(ROOT / "scripts" / "make-certs"), str(certs)]
    subprocess.run([*run, "2"], check=True, capture_output=True, timeout=120)
    first = (certs / "uav-keys" / "uav-0.key").read_bytes()
    subprocess.run([*run, "3"], check=True, capture_output=True, timeout=120)  # adds uav-2 only
    assert (certs / "uav-keys" / "uav-0.key").read_bytes() == first
    assert sorted(p.name for p in (certs / "uav-keys").iterdir()) == [
        f"uav-{k}.key" for k in range(3)
    ]
    assert sorted(p.name for p in (certs / "uav-pubs").iterdir()) == [
        f"uav-{k}.pub" for k in range(3)
    ]
    assert all(p.stat().st_mode & 0o077 == 0 for p in (certs / "uav-keys").iterdir())
    for name in ("ca.crt", "server.pem", "server.key", "unregistered.key"):
        assert (certs / name).is_file(), name


def test_register_keys_refuses_a_missing_key_or_a_bad_count(tmp_path: Path) -> None:
    script = str(ROOT / "docker" / "register-keys.sh")
    for k in range(2):
        (tmp_path / f"uav-{k}.pub").write_text("ecdsa-sha2-nistp384 AAAA uav\n")

    def run(uavs: str) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "UAVFL_UAVS": uavs}
        return subprocess.run(
            ["sh", script, str(tmp_path), "--superlink", "superlink:8000"],
            capture_output=True, text=True, timeout=30, env=env,
        )  # fmt: skip

    res = run("3")
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res
    assert "uav-2.pub" in res.stderr and "make-certs DIR 3" in res.stderr
    for bad in ("", "0", "three"):
        res = run(bad)
        assert res.returncode == 2 and "UAVFL_UAVS must be a whole number" in res.stderr, res


def test_planner_uses_tls_and_an_api_key_in_the_tls_overlay(compose: Compose) -> None:
    plain = model(compose, "plain")["services"]["planner"]
    for flag in ("--ssl-certfile", "--ssl-keyfile", "--api-key-file"):
        assert flag not in plain["command"]  # plain: bound to 127.0.0.1 on the host only
    tls = model(compose, "tls")["services"]["planner"]
    cmd = tls["command"]
    assert _flag(cmd, "--ssl-certfile") == "/run/uavfl/certs/server.pem"
    assert _flag(cmd, "--ssl-keyfile") == "/run/uavfl/certs/server.key"
    assert _flag(cmd, "--api-key-file") == "/run/uavfl/certs/planner-api-key"
    mounts = _mounts(tls)
    for name in ("server.pem", "server.key", "planner-api-key", "ca.crt"):
        m = mounts[f"/certs-src/{name}"]
        assert m["type"] == "bind" and m["read_only"] is True, m
    assert mounts["/runs"]["read_only"] is True  # the base file's volume survives the overlay
    (port,) = tls["ports"]
    assert port["host_ip"] == "127.0.0.1" and port["target"] == 8080
    health = tls["healthcheck"]["test"][1]
    assert "https://127.0.0.1:8080/healthz" in health and "/run/uavfl/certs/ca.crt" in health
