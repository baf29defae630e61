"""A regular wheel of the checkout holds one import package, uavfl, with its data, and works.

The wheel is built offline (pip wheel --no-build-isolation, setuptools from the venv) from a
copy of the checkout's packaged folders, so the work tree gets no build/ or egg-info.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import textwrap
import tomllib
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PACKAGE_DIR: dict[str, str] = PYPROJECT["tool"]["setuptools"]["package-dir"]


def _run(args, **kwargs) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, timeout=300, **kwargs)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> pathlib.Path:
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for folder in sorted(set(PACKAGE_DIR.values())):
        shutil.copytree(
            ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
        )
    out = tmp_path_factory.mktemp("wheel")
    proc = _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "--no-index", "-w", str(out), str(src)],
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (whl,) = out.glob("uavfl-*.whl")
    assert "editable" not in whl.name
    return whl


def _expected_files() -> set[str]:
    """Every module and data file of the mapped folders, at its path in the installed layout."""
    expected = set()
    for package, folder in PACKAGE_DIR.items():
        base = ROOT / folder
        for path in base.rglob("*"):
            rel = path.relative_to(base)
            if "__pycache__" in rel.parts or path.is_dir() or path.suffix == ".pyc":
                continue
            if any(other.startswith(package + ".") and rel.parts[0] == other.split(".")[-1]
                   for other in PACKAGE_DIR):  # fmt: skip
                continue  # a mapped subpackage's folder inside this one (none today)
            expected.add("/".join([*package.split("."), *rel.parts]))
    return expected


def test_wheel_holds_exactly_the_uavfl_package_and_its_data(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = [n for n in zf.namelist() if not n.endswith("/")]
        dist_info = {n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info")}
        assert len(dist_info) == 1
        (dist_info,) = dist_info
        top_level = {n.split("/")[0] for n in names} - {dist_info}
        assert top_level == {"uavfl"}, top_level
        if f"{dist_info}/top_level.txt" in names:
            assert zf.read(f"{dist_info}/top_level.txt").decode().split() == ["uavfl"]
    files = {n for n in names if not n.startswith(dist_info)}
    assert "uavfl/common/scenarios/paper18.toml" in files
    static = {p.name for p in (ROOT / "planner" / "static").iterdir() if p.is_file()}
    assert {"index.html", "app.js", "style.css"} <= static
    assert {f"uavfl/planner/static/{name}" for name in static} <= files
    # every module of every mapped folder is packaged (a subpackage missing from
    # [tool.setuptools] packages would be left out)
    missing = sorted(_expected_files() - files)
    assert not missing, f"not in the wheel (add to [tool.setuptools] package-data?): {missing}"


CHECK = textwrap.dedent(
    """
    import importlib.util, pathlib, sys
    import uavfl.planner, uavfl.common.scenario
    import uavfl.common.runconfig  # reads the packaged project.toml on import
    from uavfl.common.scenario import load_scenario
    where = pathlib.Path(uavfl.planner.__file__).resolve().parent
    assert where == pathlib.Path(sys.argv[1]).resolve(), (where, sys.argv[1])
    assert len(load_scenario().gbs) == 18  # the embedded scenario, read as package data
    assert (pathlib.Path(uavfl.planner.__file__).parent / "static" / "index.html").is_file()
    for name in ("common", "client", "server", "planner", "study"):
        assert importlib.util.find_spec(name) is None, f"top-level {name!r} importable"
    try:
        import common  # noqa: F401
    except ModuleNotFoundError:
        pass
    else:
        raise AssertionError("import common worked")
    print("ok")
    """
)


def test_unpacked_wheel_imports_as_uavfl_only(wheel, tmp_path):
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # dependencies from the venv; uavfl from the unpacked wheel, ahead of the editable install
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = _run(
        [sys.executable, "-c", CHECK, str(site / "uavfl" / "planner")], cwd=elsewhere, env=env
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stdout + proc.stderr


def test_editable_install_imports_as_uavfl_only(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = _run([sys.executable, "-c", CHECK, str(ROOT / "planner")], cwd=tmp_path, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stdout + proc.stderr
