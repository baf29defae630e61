"""The console tests' browser driver and the choice of test points on the served map."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

PATH_RGB = (255, 45, 85)  # PATH_COLOUR in planner/static/app.js
WAIT_S = 30.0  # upper bound for any single wait in the page
REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
INSTALL = REPO / "scripts" / "install-browser.sh"
CHROME_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]


def browser_ready() -> bool:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return False
    return CHROMIUM.is_file() and CHROMEDRIVER.is_file()


def ensure_browser() -> None:
    """Install chromium, chromedriver and selenium if missing; skip only if that fails."""
    if browser_ready():
        return
    try:
        proc = subprocess.run(
            ["bash", str(INSTALL), sys.executable],
            capture_output=True,
            text=True,
            timeout=900,
            check=False,
        )
        out = (proc.stdout + proc.stderr)[-1500:]
    except (OSError, subprocess.TimeoutExpired) as err:
        out = repr(err)
    if not browser_ready():
        pytest.skip(f"chromium could not be installed by {INSTALL.name}: {out}")


@contextlib.contextmanager
def chromium_driver() -> Iterator[Any]:
    """Headless Chromium (1280x800, performance and console logs kept), quit afterwards."""
    os.environ["SE_OFFLINE"] = "true"  # Selenium Manager must never try to fetch a driver
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as DriverService

    profile = tempfile.mkdtemp(prefix="uavfl-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in [*CHROME_FLAGS, f"--user-data-dir={profile}", "--window-size=1280,800"]:
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    driver = webdriver.Chrome(options=opts, service=DriverService(str(CHROMEDRIVER)))
    try:
        driver.set_script_timeout(30)
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def grid_arrays(j: dict[str, Any]) -> dict[str, Any]:
    out = np.asarray(j["outage"], dtype=float)
    return {"xs": np.asarray(j["xs"], float), "ys": np.asarray(j["ys"], float), "outage": out}


# ---------------------------------------------------------------- the browser


@dataclass
class Browser:
    driver: Any
    base: str
    requests: list[dict[str, Any]] = field(default_factory=list)

    def drain(self) -> list[dict[str, Any]]:
        """Requests the page sent since the last call (from Chromium's DevTools log)."""
        new = []
        for entry in self.driver.get_log("performance"):
            msg = json.loads(entry["message"])["message"]
            if msg.get("method") == "Network.requestWillBeSent":
                req = msg["params"]["request"]
                new.append(
                    {
                        "url": req["url"],
                        "method": req["method"],
                        "body": req.get("postData"),
                        "document": msg["params"].get("documentURL", ""),
                    }
                )
        self.requests += new
        return new

    def by_id(self, ident: str) -> Any:
        from selenium.webdriver.common.by import By

        return self.driver.find_element(By.ID, ident)

    def js(self, script: str, *args: Any) -> Any:
        return self.driver.execute_script(script, *args)

    def wait(self, cond: Any, what: str, timeout: float = WAIT_S) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            val = cond()
            if val:
                return val
            time.sleep(0.05)
        pytest.fail(f"timed out after {timeout} s waiting for {what}")

    def open(self, width: int = 1280, height: int = 800) -> None:
        """Load the console with the given viewport and wait until the map is drawn."""
        self.driver.get(self.base)
        iw, ih = self.js("return [window.innerWidth, window.innerHeight]")
        if (iw, ih) != (width, height):  # the window has chrome around the viewport
            win = self.driver.get_window_size()
            self.driver.set_window_size(win["width"] + width - iw, win["height"] + height - ih)
            self.driver.get(self.base)
        self.wait(lambda: self.by_id("map").get_attribute("data-ready") == "1", "the map")

    def type_into(self, ident: str, text: str) -> None:
        el = self.by_id(ident)
        el.clear()
        el.send_keys(text)

    def canvas_stats(self) -> dict[str, int]:
        """Distinct colours, painted and path-coloured pixels in the canvas's plot area."""
        return self.js(
            """
            const c = document.getElementById('map');
            // Only the plot area (the map itself), in device pixels.
            const [px, py, pw, ph] = c.dataset.plot.split(',').map(Number);
            const s = c.width / c.getBoundingClientRect().width;
            const d = c.getContext('2d').getImageData(
              Math.ceil(px * s), Math.ceil(py * s), Math.floor(pw * s), Math.floor(ph * s)).data;
            const seen = new Set(); let path = 0, painted = 0;
            for (let k = 0; k < d.length; k += 4) {
              const [r, g, b] = [d[k], d[k + 1], d[k + 2]];
              if (d[k + 3] > 0) painted++;
              if (seen.size < 5000) seen.add((r << 16) | (g << 8) | b);
              if (Math.abs(r - arguments[0]) < 12 && Math.abs(g - arguments[1]) < 25
                  && Math.abs(b - arguments[2]) < 25) path++;
            }
            return {colours: seen.size, path: path, painted: painted, total: d.length / 4};
            """,
            *PATH_RGB,
        )

    def click_area(self, x_m: float, y_m: float) -> None:
        """Click the map at area coordinates (metres)."""
        from selenium.webdriver.common.action_chains import ActionChains

        canvas = self.by_id("map")
        px, py, pw, ph = (float(v) for v in canvas.get_attribute("data-plot").split(","))
        aw, al = (float(v) for v in canvas.get_attribute("data-area").split(","))
        rect = canvas.rect
        cx = px + x_m / aw * pw - rect["width"] / 2  # W3C offsets are from the element's centre
        cy = py + (1 - y_m / al) * ph - rect["height"] / 2
        ActionChains(self.driver).move_to_element_with_offset(
            canvas, round(cx), round(cy)
        ).click().perform()


# ---------------------------------------------------------------- choosing test points


def _components(g: dict[str, Any], p0: float) -> tuple[np.ndarray, int]:
    from scipy import ndimage

    free = g["outage"] <= p0
    # Cells well inside the connected region only: a click is off by a pixel (~20 m) and the
    # service checks the model at 25 m resolution, so points near the boundary could disagree.
    core = ndimage.binary_erosion(free, iterations=2) & (g["outage"] <= p0 - 0.1)
    labels, n = ndimage.label(free, structure=np.ones((3, 3)))
    return np.where(core, labels, 0), n


def _far_pair(cells: np.ndarray, g: dict[str, Any]) -> tuple[list[float], list[float]]:
    pts = np.column_stack([g["xs"][cells[:, 1]], g["ys"][cells[:, 0]]])
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1) if len(pts) < 3000 else None
    if d is None:  # subsample big regions
        idx = np.random.default_rng(0).choice(len(pts), 3000, replace=False)
        pts = pts[idx]
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return pts[i].tolist(), pts[j].tolist()


def feasible_pair(g: dict[str, Any], p0: float) -> tuple[list[float], list[float]]:
    """Two far-apart interior points of the largest connected region at p0."""
    core, n = _components(g, p0)
    sizes = np.bincount(core.ravel(), minlength=n + 1)
    sizes[0] = 0
    cells = np.argwhere(core == int(np.argmax(sizes)))
    return _far_pair(cells, g)


def infeasible_pair(g: dict[str, Any], p0: float) -> tuple[list[float], list[float]] | None:
    """Interior points of the two largest connected regions at p0, or None if only one."""
    core, n = _components(g, p0)
    sizes = np.bincount(core.ravel(), minlength=n + 1)
    sizes[0] = 0
    order = np.argsort(sizes)[::-1]
    if sizes[order[1]] < 5:
        return None
    a = np.argwhere(core == order[0])
    b = np.argwhere(core == order[1])
    # The most interior-looking choice: each component's cell closest to its own centroid.
    pick = [c[np.argmin(np.linalg.norm(c - c.mean(axis=0), axis=1))] for c in (a, b)]
    return (
        [float(g["xs"][pick[0][1]]), float(g["ys"][pick[0][0]])],
        [float(g["xs"][pick[1][1]]), float(g["ys"][pick[1][0]])],
    )


def km(v: float) -> str:
    return f"{v / 1000:.3f}"


def plan_requests(reqs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in reqs if r["method"] == "POST" and r["url"].rstrip("/").endswith("/plan")]


def wait_for_outcome(page: Browser) -> str:
    """Wait until the page shows a result or a message after pressing Plan."""

    def done() -> str | None:
        if page.by_id("map").get_attribute("data-planning") == "1":
            return None
        if page.by_id("result").is_displayed():
            return "result"
        if page.by_id("message").is_displayed():
            return "message"
        return None

    return page.wait(done, "a planning outcome", timeout=60)
