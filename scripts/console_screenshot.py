"""Screenshot the planning console with a planned path (docs/console.png) in headless Chromium.

    python scripts/console_screenshot.py --model runs/latest            # starts the service
    python scripts/console_screenshot.py --url http://127.0.0.1:8000/   # a running service

Needs scripts/install-browser.sh first (Debian chromium + chromedriver, Selenium).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

from uavfl.common.processes import stop

REPO = Path(__file__).resolve().parents[1]
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
# `uavfl serve` exactly as the console script runs it.
UAVFL = [sys.executable, "-m", "uavfl"]


@contextlib.contextmanager
def serve(model: str) -> Iterator[str]:
    """Run the planning service on a free loopback port; stopped by PID on exit."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [*UAVFL, "serve", "--model", model, "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen(cmd, cwd=REPO)
    base = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + 300  # start-up rasters the map and compiles kernels
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(base + "model", timeout=2).status_code == 200:
                    break
            time.sleep(0.2)
        else:
            raise SystemExit(f"the service did not start (exit code {proc.poll()})")
        yield base
    finally:
        stop(proc, grace_s=10)


def far_pair(base: str, p0: float) -> tuple[list[float], list[float]]:
    """Two far-apart interior points of the largest region connected at p0 on GET /map."""
    from scipy import ndimage

    j = httpx.get(base + "map", params={"step_m": 100}, timeout=30).json()
    out, xs, ys = np.asarray(j["outage"]), np.asarray(j["xs"]), np.asarray(j["ys"])
    labels, _ = ndimage.label(out <= p0, structure=np.ones((3, 3)))
    core = ndimage.binary_erosion(out <= p0, iterations=2)
    sizes = np.bincount(np.where(core, labels, 0).ravel())
    sizes[0] = 0
    cells = np.argwhere(core & (labels == int(np.argmax(sizes))))
    if len(cells) > 2000:
        cells = cells[np.random.default_rng(0).choice(len(cells), 2000, replace=False)]
    pts = np.column_stack([xs[cells[:, 1]], ys[cells[:, 0]]])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    a, b = np.unravel_index(np.argmax(d), d.shape)
    return pts[a].tolist(), pts[b].tolist()


Pair = tuple[list[float], list[float]]


def shoot(base: str, out: Path, p0: float, mode: str, pair: Pair) -> None:
    os.environ["SE_OFFLINE"] = "true"  # never let Selenium Manager fetch anything
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    profile = tempfile.mkdtemp(prefix="uavfl-shot-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for flag in [*FLAGS, f"--user-data-dir={profile}", "--window-size=1280,800"]:
        opts.add_argument(flag)
    drv = webdriver.Chrome(options=opts, service=Service("/usr/bin/chromedriver"))
    try:
        drv.get(base)
        iw, ih = drv.execute_script("return [innerWidth, innerHeight]")
        win = drv.get_window_size()
        drv.set_window_size(win["width"] + 1280 - iw, win["height"] + 800 - ih)
        drv.get(base)
        _wait(lambda: drv.find_element(By.ID, "map").get_attribute("data-ready") == "1")
        p = drv.find_element(By.ID, "p0")
        p.clear()
        p.send_keys(f"{p0:.2f}")
        Select(drv.find_element(By.ID, "mode")).select_by_value(mode)
        ids = ("start-x", "start-y", "goal-x", "goal-y")
        for ident, v in zip(ids, [*pair[0], *pair[1]], strict=True):
            el = drv.find_element(By.ID, ident)
            el.clear()
            el.send_keys(f"{v / 1000:.3f}")
        drv.find_element(By.ID, "plan-btn").click()
        _wait(lambda: drv.find_element(By.ID, "map").get_attribute("data-planning") == "0")
        if not drv.find_element(By.ID, "result").is_displayed():
            raise SystemExit("no path: " + drv.find_element(By.ID, "message").text)
        drv.execute_script("document.activeElement.blur()")
        out.parent.mkdir(parents=True, exist_ok=True)
        drv.save_screenshot(str(out))
    finally:
        drv.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _wait(cond: object, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return
        time.sleep(0.1)
    raise SystemExit("timed out waiting for the console")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", help="model file or training output folder to serve")
    src.add_argument("--url", help="base URL of a running service (127.0.0.1 only)")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "console.png", help="PNG to write")
    ap.add_argument("--p0", type=float, default=0.3, help="outage threshold")
    ap.add_argument("--mode", choices=("fast", "paper"), default="fast", help="planner mode")
    ap.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), help="metres")
    ap.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"), help="metres")
    args = ap.parse_args()
    with contextlib.ExitStack() as stack:
        base = args.url.rstrip("/") + "/" if args.url else stack.enter_context(serve(args.model))
        if args.start and args.goal:
            pair = (list(args.start), list(args.goal))
        else:
            pair = far_pair(base, args.p0)
        shoot(base, args.out, args.p0, args.mode, pair)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
