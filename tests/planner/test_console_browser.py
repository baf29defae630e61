"""End-to-end tests of the planning console in real headless Chromium against a real uvicorn."""

from __future__ import annotations

import json
import math
import re
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.planner.browsertest_support import (
    Browser,
    chromium_driver,
    ensure_browser,
    feasible_pair,
    grid_arrays,
    infeasible_pair,
    km,
    plan_requests,
    wait_for_outcome,
)
from tests.planner.plannertest_support import TrainedModels, run_server

# Pairs are chosen on the 100 m grid of cell centres; the planner's raster bounds each cell by
# its corners' maximum, so a pair chosen at P0 - SLACK is feasible at P0.
SLACK = 0.05

# ---------------------------------------------------------------- browser availability


@pytest.fixture(scope="module")
def browser_installed() -> None:
    ensure_browser()


# ---------------------------------------------------------------- the real service


@dataclass
class Service:
    base: str  # with a trailing slash, as the page's own URLs
    model_dir: Path


@pytest.fixture(scope="module")
def service(trained: TrainedModels, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """`uavfl serve` on a free 127.0.0.1 port following a training output folder."""
    model_dir = tmp_path_factory.mktemp("console-model")
    shutil.copyfile(trained.round1, model_dir / "global_model.safetensors")
    log = tmp_path_factory.mktemp("console-service") / "serve.log"
    # run_server stops the process by its PID when this fixture is torn down, even on failure.
    with run_server(model_dir, log) as srv:
        yield Service(srv.base.rstrip("/") + "/", model_dir)


@pytest.fixture(scope="module")
def grid(service: Service) -> dict[str, Any]:
    """The map the page plans on by default, as numpy arrays: the bound at confidence 0.95
    (the page's default), so pairs chosen on it are the ones the page's requests can join."""
    j = httpx.get(service.base + "map", params={"step_m": 100, "confidence": 0.95}, timeout=30)
    d = j.json()
    assert d["bound"] is not None and d["confidence"] == 0.95
    return grid_arrays({**d, "outage": d["bound"]})


@pytest.fixture(scope="module")
def browser(browser_installed: None, service: Service) -> Iterator[Browser]:
    with chromium_driver() as driver:
        yield Browser(driver, service.base)


@pytest.fixture
def page(browser: Browser) -> Browser:
    browser.open()
    browser.drain()
    return browser


# ---------------------------------------------------------------- the tests


def test_map_renders_with_model_info(page: Browser, service: Service) -> None:
    stats = page.canvas_stats()
    # A drawn colour map has many distinct colours; a blank or failed canvas has one or two.
    assert stats["colours"] > 200, stats
    assert stats["painted"] > 0.99 * stats["total"], stats
    assert stats["path"] < 20, "no path is drawn before planning"
    meta = httpx.get(service.base + "model", timeout=10).json()
    assert page.by_id("model-version").text == meta["version"]
    assert page.by_id("model-round").text == str(meta["round"])
    assert page.by_id("model-created").text.startswith(meta["created_at"][:10])
    assert page.by_id("service-status").text == "service ok"
    # At 1280x800 the whole map and the Plan button are on screen without scrolling.
    fits = page.js(
        """
        const h = window.innerHeight, w = window.innerWidth;
        const c = document.getElementById('map').getBoundingClientRect();
        const b = document.getElementById('plan-btn').getBoundingClientRect();
        return [c.bottom <= h, c.right <= w, b.bottom <= h, b.right <= w,
                document.documentElement.scrollWidth <= w, c.width >= 500];
        """
    )
    assert fits == [True] * 6, fits


def test_click_start_goal_and_plan_draws_path(
    page: Browser, service: Service, grid: dict[str, Any]
) -> None:
    p0 = 0.3
    start, goal = feasible_pair(grid, p0 - SLACK)
    page.type_into("p0", f"{p0}")
    page.click_area(*start)
    page.click_area(*goal)
    # The clicks landed where intended (one CSS pixel is ~20 m on a 500 px plot).
    got = [float(page.by_id(k).get_attribute("value")) * 1000 for k in ("start-x", "start-y")]
    assert math.dist(got, start) < 60, (got, start)
    got = [float(page.by_id(k).get_attribute("value")) * 1000 for k in ("goal-x", "goal-y")]
    assert math.dist(got, goal) < 60, (got, goal)
    before = page.canvas_stats()["path"]

    page.by_id("plan-btn").click()
    assert wait_for_outcome(page) == "result", page.by_id("message").text

    sent = plan_requests(page.drain())
    assert len(sent) == 1
    body = json.loads(sent[0]["body"])
    assert body["p0"] == pytest.approx(p0)
    # The same request straight to the service (deterministic per seed) gives the shown numbers.
    ref = httpx.post(service.base + "plan", json=body, timeout=60).json()
    assert page.by_id("r-waypoints").text == str(len(ref["waypoints"]))
    assert f"{round(ref['length_m']):,} m" in page.by_id("r-length").text
    assert f"{round(ref['flight_time_s']):,} s" in page.by_id("r-time").text
    assert page.by_id("r-outage").text.startswith(f"{ref['max_outage']:.3f}")
    assert re.fullmatch(r"\d+ ms", page.by_id("r-planning").text)
    assert page.by_id("map").get_attribute("data-path-points") == str(len(ref["waypoints"]))
    after = page.canvas_stats()["path"]
    # The path line is 2.5 CSS px wide: even with waypoint dots drawn over it and anti-aliased
    # edges it leaves well over half a path-coloured device pixel per pixel of its length.
    plot_w = float(page.by_id("map").get_attribute("data-plot").split(",")[2])
    area_w = float(page.by_id("map").get_attribute("data-area").split(",")[0])
    length_px = ref["length_m"] / area_w * plot_w * page.js("return window.devicePixelRatio")
    assert after - before > 0.5 * length_px, (before, after, length_px)


def test_infeasible_pair_shows_reason_and_use_p0(
    page: Browser, service: Service, grid: dict[str, Any]
) -> None:
    for p0 in (0.1, 0.2, 0.3, 0.4):
        pair = infeasible_pair(grid, p0)
        if pair is None:
            continue
        body = {"start": pair[0], "goal": pair[1], "p0": p0, "mode": "fast", "seed": 0}
        ref = httpx.post(service.base + "plan", json=body, timeout=60)
        if ref.status_code == 409 and ref.json()["detail"].get("reason") == "infeasible":
            break
    else:
        pytest.fail("the test model has no pair that the service calls infeasible at P0 <= 0.4")
    detail = ref.json()["detail"]
    min_p0 = detail["min_feasible_p0"]
    assert isinstance(min_p0, float) and p0 < min_p0 < 0.99, detail

    # Keyboard only: typed coordinates, Enter in the last field sends the form.
    from selenium.webdriver.common.keys import Keys

    page.type_into("start-x", km(pair[0][0]))
    page.type_into("start-y", km(pair[0][1]))
    page.type_into("goal-x", km(pair[1][0]))
    page.type_into("p0", f"{p0}")
    page.type_into("goal-y", km(pair[1][1]) + Keys.ENTER)
    assert wait_for_outcome(page) == "message"
    text = page.by_id("message").text
    assert "different connected regions" in text, text
    assert f"{min_p0:.3f}" in text, text
    button = page.by_id("use-p0-btn")
    suggested = math.ceil(min_p0 * 100 - 1e-9) / 100
    assert button.is_displayed() and button.text == f"Use P0 = {suggested:.2f}"
    assert not page.by_id("result").is_displayed()

    page.drain()
    button.click()
    assert wait_for_outcome(page) == "result", page.by_id("message").text
    assert page.by_id("p0").get_attribute("value") == f"{suggested:.2f}"
    sent = plan_requests(page.drain())
    assert len(sent) == 1 and json.loads(sent[0]["body"])["p0"] == pytest.approx(suggested)
    assert float(page.by_id("r-outage").text.split()[0]) <= suggested
    assert int(page.by_id("map").get_attribute("data-path-points")) >= 2


@pytest.mark.parametrize(
    ("field_id", "text", "expected"),
    [
        ("start-x", "abc", "is not a number"),
        ("start-y", "", "is empty"),
        ("goal-x", "12", "outside the area"),
        ("goal-y", "-0.5", "outside the area"),
        ("goal-y", "20000 m", "outside the area"),
        ("start-x", "NaN", "is not a number"),
        ("budget", "-1", "must be a number of seconds"),
        ("budget", "1e9", "must be a number of seconds above 0 and at most"),
    ],
)
def test_bad_typed_coordinates_are_refused(
    page: Browser, grid: dict[str, Any], field_id: str, text: str, expected: str
) -> None:
    start, goal = feasible_pair(grid, 0.3)
    for ident, val in zip(("start-x", "start-y", "goal-x", "goal-y"), (*start, *goal), strict=True):
        page.type_into(ident, km(val))
    page.type_into(field_id, text)
    page.drain()
    page.by_id("plan-btn").click()
    msg = page.wait(lambda: page.by_id("message").is_displayed() and page.by_id("message"), "msg")
    assert "Not sent" in msg.text and expected in msg.text, msg.text
    assert page.by_id(field_id).get_attribute("aria-invalid") == "true"
    assert page.js("return document.activeElement.id") == field_id
    time.sleep(0.3)  # a request, if the page wrongly sent one, would have started by now
    assert plan_requests(page.drain()) == []
    assert not page.by_id("result").is_displayed()


def test_paper_mode_with_a_tiny_budget(page: Browser, grid: dict[str, Any]) -> None:
    """The mode and budget reach the service; a budget it cannot meet is explained in words."""
    from selenium.webdriver.support.ui import Select

    start, goal = feasible_pair(grid, 0.5 - SLACK)
    for ident, val in zip(("start-x", "start-y", "goal-x", "goal-y"), (*start, *goal), strict=True):
        page.type_into(ident, km(val))
    page.type_into("p0", "0.5")
    Select(page.by_id("mode")).select_by_value("paper")
    page.type_into("budget", "0.05")
    page.by_id("plan-btn").click()
    outcome = wait_for_outcome(page)
    sent = plan_requests(page.drain())
    assert len(sent) == 1
    body = json.loads(sent[0]["body"])
    assert body["mode"] == "paper" and body["time_budget_s"] == pytest.approx(0.05)
    if outcome == "message":  # the usual case: 50 ms is far too little for Algorithm 2
        text = page.by_id("message").text
        assert "used up its time budget" in text, text
        assert not page.by_id("use-p0-btn").is_displayed()
    else:
        assert page.by_id("r-mode").text.startswith("paper /")


def test_keyboard_focus_order(page: Browser) -> None:
    from selenium.webdriver.common.keys import Keys

    page.by_id("start-x").click()
    order = ["start-x"]
    for _ in range(11):
        page.driver.switch_to.active_element.send_keys(Keys.TAB)
        order.append(page.js("return document.activeElement.id"))
    assert order == [
        "start-x",
        "start-y",
        "goal-x",
        "goal-y",
        "p0-range",
        "p0",
        "confidence",
        "show-bound",
        "mode",
        "budget",
        "plan-btn",
        "clear-btn",
    ]
    # Every form control has an accessible name.
    unnamed = page.js(
        """
        return [...document.querySelectorAll('input, select, button')]
          .filter(e => !e.hidden && !(e.labels && e.labels.length) && !e.getAttribute('aria-label')
                       && !e.textContent.trim())
          .map(e => e.id);
        """
    )
    assert unnamed == []


def test_narrow_window_has_no_horizontal_scroll(browser: Browser) -> None:
    try:
        browser.open(width=400, height=800)
        dims = browser.js(
            "const c = document.getElementById('map').getBoundingClientRect();"
            "return [document.documentElement.scrollWidth, window.innerWidth, c.right];"
        )
        assert dims[0] <= dims[1] and dims[2] <= dims[1], dims
        assert browser.canvas_stats()["colours"] > 200
        plan = browser.by_id("plan-btn")
        browser.js("arguments[0].scrollIntoView()", plan)
        assert plan.is_displayed()
    finally:
        browser.open()


def test_page_follows_a_newer_model(
    browser: Browser, trained: TrainedModels, tmp_path: Path
) -> None:
    """On its own service and folder, so the module's service stays on round 1 in any order."""
    from uavfl.common.files import atomic_write_bytes
    from uavfl.common.modelfile import load_model

    model_dir = tmp_path / "model"
    model_dir.mkdir()
    shutil.copyfile(trained.round1, model_dir / "global_model.safetensors")
    with run_server(model_dir, tmp_path / "serve.log") as srv:
        page = Browser(browser.driver, srv.base.rstrip("/") + "/")
        page.open()
        page.drain()
        old = page.by_id("model-version").text
        old_pixels = page.js("return document.getElementById('map').toDataURL()")
        _, newer = load_model(trained.round2)
        assert newer.version != old
        # As a training run does: the new round atomically replaces global_model.safetensors.
        atomic_write_bytes(model_dir / "global_model.safetensors", trained.round2.read_bytes())
        # The service notices the new file, then the page's next /model poll (every 5 s) sees it.
        page.wait(lambda: page.by_id("model-version").text == newer.version, "the new model", 45)
        assert page.by_id("model-round").text == str(newer.round)
        page.wait(
            lambda: page.by_id("map").get_attribute("data-version") == newer.version,
            "the new map",
            10,
        )
        assert any("/map?" in r["url"] for r in page.drain()), "the map was fetched again"
        assert page.canvas_stats()["colours"] > 200
        # round 2 has a shifted outage logit: the redrawn map differs from the old one.
        assert page.js("return document.getElementById('map').toDataURL()") != old_pixels


def test_page_requests_only_the_service(page: Browser, grid: dict[str, Any]) -> None:
    """Loading the console, drawing the map and planning a path: every request the page makes
    goes to the service, and no script error is logged."""
    page.requests.clear()
    page.driver.get_log("browser")  # only this test's entries from here on
    page.open()
    p0 = 0.3
    start, goal = feasible_pair(grid, p0 - SLACK)
    from selenium.webdriver.common.keys import Keys

    page.type_into("start-x", km(start[0]))
    page.type_into("start-y", km(start[1]))
    page.type_into("goal-x", km(goal[0]))
    page.type_into("p0", f"{p0}")
    page.type_into("goal-y", km(goal[1]) + Keys.ENTER)
    assert wait_for_outcome(page) == "result", page.by_id("message").text
    page.drain()
    # Everything the console's documents asked for: only the service's own URLs (or data:).
    mine = {r["url"] for r in page.requests if r["document"].startswith(page.base)}
    assert any(u.endswith("/model") for u in mine) and any("/map?" in u for u in mine)
    assert any(u.endswith("/app.js") for u in mine) and any(u.endswith("/style.css") for u in mine)
    assert any(u.rstrip("/").endswith("/plan") for u in mine)
    foreign = [u for u in mine if not (u.startswith(page.base) or u.startswith("data:"))]
    assert foreign == [], foreign
    # And nothing at all in this browser went over the network to any other host.
    net = {r["url"] for r in page.requests if re.match(r"(https?|wss?|ftp)://", r["url"])}
    assert [u for u in net if not u.startswith(page.base)] == []
    errors = [e for e in page.driver.get_log("browser") if e["level"] == "SEVERE"]
    assert [e for e in errors if e.get("source") != "network"] == [], errors


def test_bound_contour_is_drawn_and_expected_outage_time_shown(
    page: Browser, service: Service, grid: dict[str, Any]
) -> None:
    """The bound's P0 contour (dashed orange) beside the mean's, the confidence sent, the
    expected outage time and the bound shown; confidence off removes the bound contour."""
    from selenium.webdriver.support.ui import Select

    def orange() -> int:  # pixels of the bound contour's colour (#ff9500) in the plot
        return int(
            page.js(
                """
                const c = document.getElementById('map');
                const [px, py, pw, ph] = c.dataset.plot.split(',').map(Number);
                const s = c.width / c.getBoundingClientRect().width;
                const d = c.getContext('2d').getImageData(Math.ceil(px * s), Math.ceil(py * s),
                  Math.floor(pw * s), Math.floor(ph * s)).data;
                let n = 0;
                for (let k = 0; k < d.length; k += 4)
                  if (d[k] > 230 && Math.abs(d[k + 1] - 149) < 30 && d[k + 2] < 60) n++;
                return n;
                """
            )
        )

    page.type_into("p0", "0.3")
    canvas = page.by_id("map")
    page.wait(lambda: int(canvas.get_attribute("data-bound-segments") or 0) > 0, "bound contour")
    assert canvas.get_attribute("data-bound-confidence") == "0.95"
    with_bound = orange()
    assert with_bound > 200, with_bound
    page.by_id("show-bound").click()  # the toggle hides it
    assert canvas.get_attribute("data-bound-segments") == "0" and orange() < with_bound / 10
    page.by_id("show-bound").click()
    assert int(canvas.get_attribute("data-bound-segments")) > 0

    start, goal = feasible_pair(grid, 0.3 - SLACK)
    for ident, val in zip(("start-x", "start-y", "goal-x", "goal-y"), (*start, *goal), strict=True):
        page.type_into(ident, km(val))
    page.drain()
    page.by_id("plan-btn").click()
    assert wait_for_outcome(page) == "result", page.by_id("message").text
    sent = plan_requests(page.drain())
    body = json.loads(sent[0]["body"])
    assert body["confidence"] == 0.95
    ref = httpx.post(service.base + "plan", json=body, timeout=60).json()
    assert page.by_id("r-expected").text == f"{ref['expected_outage_time_s']:.1f} s"
    assert page.by_id("r-bound").text == f"{ref['max_bound']:.3f} (confidence 0.95)"

    # Confidence off: the map is fetched without the bound, no bound contour, null is sent.
    Select(page.by_id("confidence")).select_by_value("off")
    page.wait(lambda: canvas.get_attribute("data-bound-segments") == "0", "no bound contour")
    page.drain()
    page.by_id("plan-btn").click()
    assert wait_for_outcome(page) == "result", page.by_id("message").text
    body = json.loads(plan_requests(page.drain())[0]["body"])
    assert body["confidence"] is None
    assert page.by_id("r-bound").text.startswith("– (confidence off)")
    Select(page.by_id("confidence")).select_by_value("0.95")
