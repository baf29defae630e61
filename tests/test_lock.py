"""requirements/lock.txt pins every distribution that uavfl[dev] needs, and the venv matches it.

The lock is compiled by pip-compile from pyproject.toml (docs/development.md "Dependencies and
the lock"); scripts/setup, scripts/build-wheels and the image build install with it as constraints.
"""

from __future__ import annotations

import importlib.metadata as md
import pathlib
import re
import tomllib

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)\s*$")


def read_lock() -> tuple[dict[str, str], dict[str, list[str]]]:
    """{name: version} of the pins, and {name: its `# via` lines} (pip-compile's annotations)."""
    pins: dict[str, str] = {}
    via: dict[str, list[str]] = {}
    current = None
    for line in LOCK.read_text().splitlines():
        if m := PIN.match(line):
            current = canonicalize_name(m[1])
            assert current not in pins, f"{current} pinned twice"
            pins[current] = m[2]
            via[current] = []
        elif current and line.startswith("    #"):
            via[current].append(line.strip("# ").removeprefix("via").strip())
        elif line.strip() and not line.startswith("#"):
            raise AssertionError(f"lock line that is no pin: {line!r}")
    return pins, via


def project_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [
        Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["dev"]
    ]


def _applies(req: Requirement, extras: frozenset[str]) -> bool:
    if req.marker is None:
        return True
    env = default_environment()
    return any(req.marker.evaluate({**env, "extra": e}) for e in extras | {""})


def installed_tree() -> dict[str, str]:
    """{name: installed version} of every distribution that uavfl[dev] needs, transitively."""
    seen: dict[str, set[str]] = {}
    versions: dict[str, str] = {}
    todo = [r for r in project_requirements() if _applies(r, frozenset())]
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        extras = set(req.extras)
        if name in seen and extras <= seen[name]:
            continue
        seen.setdefault(name, set()).update(extras)
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            raise AssertionError(f"{name} (needed by uavfl[dev]) is not installed") from None
        versions[name] = dist.version
        for raw in dist.requires or []:
            child = Requirement(raw)
            if _applies(child, frozenset(seen[name])):
                todo.append(child)
    return versions


def test_every_project_requirement_is_pinned_and_allowed():
    pins, via = read_lock()
    for req in project_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req} is not in {LOCK.name}: refresh the lock"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"{LOCK.name} pins {name}=={pins[name]}, pyproject wants {req}: refresh the lock"
        )
    # ... and the lock was compiled from this list (no requirement dropped from pyproject since)
    direct = {name for name, lines in via.items() if any("pyproject.toml" in x for x in lines)}
    assert direct == {canonicalize_name(r.name) for r in project_requirements()}


def test_torch_is_the_cpu_build():
    pins, _ = read_lock()
    assert pins["torch"] == "2.13.0+cpu"
    assert not [name for name in pins if name.startswith(("nvidia-", "triton"))]


def test_lock_pins_every_installed_dependency_at_its_version():
    pins, _ = read_lock()
    tree = installed_tree()
    assert "torch" in tree and "flwr" in tree and "pytest" in tree  # the walk found the tree
    missing = sorted(set(tree) - set(pins))
    assert not missing, f"needed by uavfl[dev] but not pinned in {LOCK.name}: {missing}"
    drift = {n: (v, pins[n]) for n, v in tree.items() if v != pins[n]}
    assert not drift, f"installed vs locked (run scripts/setup): {drift}"
