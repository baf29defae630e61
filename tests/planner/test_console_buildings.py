"""The console draws the served model's buildings (headless Chromium against a real uvicorn):
all of a city-18 model's, under the path, and none for a paper-18 model."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.planner.browsertest_support import Browser, chromium_driver, ensure_browser
from tests.planner.plannertest_support import run_server, untrained_model
from uavfl.common.scenario import city_buildings, load_scenario


@pytest.fixture(scope="module")
def driver() -> Iterator[Any]:
    ensure_browser()
    with chromium_driver() as d:
        yield d


def _open(driver: Any, base: str) -> Browser:
    page = Browser(driver, base.rstrip("/") + "/")
    page.open()
    page.wait(lambda: page.by_id("service-status").text == "service ok", "the model info")
    return page


def _plot_pixels(page: Browser) -> np.ndarray:
    """The plot area of the canvas as a (h, w, 4) uint8 array, in device pixels."""
    w, h, data = page.js(
        """
        const c = document.getElementById('map');
        const [px, py, pw, ph] = c.dataset.plot.split(',').map(Number);
        const s = c.width / c.getBoundingClientRect().width;
        const x = Math.ceil(px * s), y = Math.ceil(py * s);
        const w = Math.floor(pw * s), h = Math.floor(ph * s);
        const d = c.getContext('2d').getImageData(x, y, w, h).data;
        return [w, h, Array.from(d)];
        """
    )
    return np.asarray(data, dtype=np.uint8).reshape(h, w, 4)


def _to_pixel(page: Browser, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Device-pixel (column, row) in _plot_pixels of area coordinates."""
    canvas = page.by_id("map")
    px, py, pw, ph = (float(v) for v in canvas.get_attribute("data-plot").split(","))
    aw, al = (float(v) for v in canvas.get_attribute("data-area").split(","))
    s = page.js(
        "const c = document.getElementById('map');return c.width / c.getBoundingClientRect().width;"
    )
    col = np.floor((px + x_m / aw * pw) * s) - np.ceil(px * s)
    row = np.floor((py + (1 - y_m / al) * ph) * s) - np.ceil(py * s)
    return col.astype(int), row.astype(int)


def test_a_city_model_draws_every_building(driver: Any, tmp_path: Path) -> None:
    untrained_model(tmp_path / "global_model.safetensors", "city-18")
    b = city_buildings(load_scenario("city-18"))
    with run_server(tmp_path, tmp_path / "serve.log", "--scenario", "city-18") as srv:
        page = _open(driver, srv.base)
        canvas = page.by_id("map")
        page.wait(lambda: canvas.get_attribute("data-buildings") == str(len(b)), "buildings")
        legend = page.by_id("buildings-legend")
        assert legend.is_displayed()
        assert f"{len(b):,}" in legend.text and "up to 90 m" in legend.text, legend.text
        on = _plot_pixels(page)

        page.by_id("show-buildings").click()  # the layer off: the map alone
        page.wait(lambda: canvas.get_attribute("data-buildings") == "0", "buildings hidden")
        off = _plot_pixels(page)
        page.by_id("show-buildings").click()
        page.wait(lambda: canvas.get_attribute("data-buildings") == str(len(b)), "shown again")
        assert np.array_equal(_plot_pixels(page), on)
        # Pixel positions while the service is up: once it stops, the page's status change may
        # re-lay the canvas out, and positions read then no longer match `on`.
        tall = b[b[:, 4] >= 90.0]
        col, row = _to_pixel(page, (tall[:, 0] + tall[:, 2]) / 2, (tall[:, 1] + tall[:, 3]) / 2)

    lum_on = on[..., :3].astype(float).mean(axis=-1)
    lum_off = off[..., :3].astype(float).mean(axis=-1)
    darker = lum_on < lum_off - 8
    # A fraction alpha = 0.3 of the land is built; footprints are ~1.8 px with anti-aliased
    # edges, so between that and about twice it of the pixels are darkened, the rest untouched.
    assert 0.25 < darker.mean() < 0.75, darker.mean()
    assert np.all(lum_on <= lum_off + 1)  # the layer only darkens
    # The centre pixel of each of the tallest buildings (90 m: the darkest class, alpha 0.5)
    # is half-way from the map's colour to the buildings' (20, 20, 20): at least 40% of the way.
    inside = (col >= 0) & (row >= 0) & (col < on.shape[1]) & (row < on.shape[0])
    col, row = col[inside], row[inside]
    frac = (lum_off[row, col] - lum_on[row, col]) / np.maximum(lum_off[row, col] - 20.0, 1.0)
    assert len(frac) > 1000 and np.mean(frac > 0.4) > 0.9, np.percentile(frac, [5, 50, 95])


def test_a_paper_model_draws_no_buildings(driver: Any, tmp_path: Path) -> None:
    untrained_model(tmp_path / "global_model.safetensors", "paper-18")
    with run_server(tmp_path, tmp_path / "serve.log") as srv:
        page = _open(driver, srv.base)
        canvas = page.by_id("map")
        page.wait(lambda: canvas.get_attribute("data-buildings") == "0", "no buildings")
        assert any(r["url"] == srv.base + "/scenario" for r in page.drain()), "no GET /scenario"
        assert not page.by_id("buildings-legend").is_displayed()
        assert page.canvas_stats()["painted"] > 0.99 * page.canvas_stats()["total"]
