"""The layer contract ([tool.importlinter] in pyproject.toml), checked by import-linter.

import-linter (grimp) finds a package through the import system and then reads the package's
folder. The editable install maps uavfl.common to common/ and so on, so uavfl's own folder
(uavfl/) holds only the root package: run in the checkout, lint-imports sees none of the
subpackages ("module uavfl.study does not exist"). So this builds the installed layout as a
view of symlinks in a temporary folder (uavfl/ -> uavfl/*.py, uavfl/common -> common/, ... from
[tool.setuptools.package-dir]) and runs lint-imports there against the checkout's
pyproject.toml.

    .venv/bin/python tests/test_layers.py     # prints lint-imports' report; exit 1 if broken
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def build_view(dest: pathlib.Path) -> pathlib.Path:
    """Symlink the checkout's folders into the installed package layout under `dest`."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    package_dir: dict[str, str] = pyproject["tool"]["setuptools"]["package-dir"]
    # parents first, so that a subpackage's link lands inside its parent's folder
    for package, folder in sorted(package_dir.items(), key=lambda kv: kv[0].count(".")):
        target = dest.joinpath(*package.split("."))
        source = ROOT / folder
        if any(other.startswith(package + ".") for other in package_dir):
            # a parent of mapped subpackages: a real folder with links to its own files
            target.mkdir(parents=True, exist_ok=True)
            for entry in source.iterdir():
                if entry.name != "__pycache__" and not (target / entry.name).exists():
                    (target / entry.name).symlink_to(entry)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.symlink_to(source, target_is_directory=True)
    return dest


def lint_imports(*, capture: bool) -> subprocess.CompletedProcess[str]:
    exe = pathlib.Path(sys.executable).with_name("lint-imports")
    with tempfile.TemporaryDirectory(prefix="uavfl-layers-") as tmp:
        view = build_view(pathlib.Path(tmp))
        env = {**os.environ, "PYTHONPATH": str(view)}
        return subprocess.run(
            [str(exe), "--no-cache", "--no-logo", str(ROOT / "pyproject.toml")],
            cwd=view,  # lint-imports puts its working directory first on sys.path
            env=env,
            capture_output=capture,
            text=True,
            timeout=300,
        )


def test_view_holds_every_subpackage(tmp_path):
    view = build_view(tmp_path)
    for sub in ("common", "client", "server", "planner", "study"):
        assert (view / "uavfl" / sub / "__init__.py").is_file(), sub
    assert (view / "uavfl" / "cli.py").is_file()


def test_layer_contract_is_kept():
    proc = lint_imports(capture=True)
    report = proc.stdout + proc.stderr
    assert "does not exist" not in report, report
    assert proc.returncode == 0, report


if __name__ == "__main__":
    raise SystemExit(lint_imports(capture=False).returncode)
