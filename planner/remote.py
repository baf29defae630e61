"""Asking a running planning service for a path over HTTP, and showing its answer as a table."""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavfl.common.errors import ConfigError, ModelUnavailable, PlanFailure, UavflError


def explain_refusal(detail: Any) -> str:
    """One line for a 409 or 422 body: the planner's reason, or the invalid fields."""
    if isinstance(detail, dict):
        out = f"{detail.get('reason')}: {detail.get('message')}"
        conf = detail.get("confidence")
        at = f" at confidence {conf:g}" if isinstance(conf, int | float) else ""
        if detail.get("min_feasible_p0") is not None:
            out += f"; the least P0 that connects them{at} is {detail['min_feasible_p0']}"
        mean = detail.get("min_feasible_p0_mean")
        if at and mean is not None and mean != detail.get("min_feasible_p0"):
            out += f" ({mean} on the predicted outage alone, --confidence off)"
        return out
    if isinstance(detail, list):
        return "invalid request: " + "; ".join(
            f"{d.get('field') or d.get('loc')}: {d.get('msg')}"
            for d in detail
            if isinstance(d, dict)
        )
    return str(detail)


def _poll_get(
    url: str,
    ok: Callable[[Any], bool],
    timeout_s: float,
    poll_s: float,
    check: Callable[[], None] | None = None,
) -> float | None:
    """GET url every poll_s until ok(response): the seconds that took, or None after timeout_s
    (bounded in count too). `check` runs before each look and may raise (the service died)."""
    import httpx

    t0 = time.perf_counter()
    # One client for every look: httpx.get builds a client (and its TLS context) per call,
    # ~36 ms of CPU here, which at 5 looks a second took a fifth of a core from the service
    # building its raster; a reused client's look costs ~0.3 ms.
    with httpx.Client(timeout=2.0) as client:
        for _ in range(int(timeout_s / poll_s) + 1):
            if check is not None:
                check()
            try:
                if ok(client.get(url)):
                    return time.perf_counter() - t0
            except (httpx.HTTPError, ValueError):
                pass  # not listening, or not serving yet
            if time.perf_counter() - t0 > timeout_s:
                break
            time.sleep(poll_s)
    return None


def _exited(
    proc: subprocess.Popen[bytes] | None, fail: Callable[[str], UavflError]
) -> Callable[[], None]:
    """A `check` for _poll_get: raises fail(...) once the launched service has exited."""

    def check() -> None:
        if proc is not None and proc.poll() is not None:
            raise fail(f"the planning service exited with code {proc.returncode}")

    return check


def wait_model(
    base_url: str,
    version: str,
    calibrated: bool,
    timeout_s: float = 120.0,
    poll_s: float = 0.1,
    proc: subprocess.Popen[bytes] | None = None,
) -> float:
    """Poll GET base_url/model until the service serves `version`, calibrated or not as asked
    (a service following a file may still serve what was there before): the seconds that took.
    UavflError when `proc` (the service launched) exits first or that does not happen within
    timeout_s."""
    seen = ["nothing"]

    def ok(res: Any) -> bool:
        if res.status_code != 200:
            return False
        body = res.json()
        now = (body.get("version"), bool(body.get("planner", {}).get("calibrated")))
        seen[0] = f"{now[0]} ({'calibrated' if now[1] else 'uncalibrated'})"
        return now == (version, calibrated)

    took = _poll_get(
        base_url.rstrip("/") + "/model", ok, timeout_s, poll_s, _exited(proc, UavflError)
    )
    if took is None:
        want = "calibrated" if calibrated else "uncalibrated"
        raise UavflError(
            f"the planning service did not serve model {version} ({want}) within "
            f"{timeout_s:.0f} s (it serves {seen[0]}); see its log"
        )
    return took


def wait_healthy(
    base_url: str,
    proc: subprocess.Popen[bytes] | None = None,
    timeout_s: float = 180.0,
    log: Path | None = None,
    poll_s: float = 0.05,
    tail_chars: int = 0,
) -> float:
    """Poll GET base_url/healthz until it answers 200: the seconds that took.

    UavflError naming `log` (and, with tail_chars, quoting its end) when `proc` (the service
    launched) exits first or no 200 comes within timeout_s; the polls are bounded in count too."""

    def fail(why: str) -> UavflError:
        if log is None:
            return UavflError(why)
        tail = log.read_text(errors="replace")[-tail_chars:] if tail_chars and log.exists() else ""
        return UavflError(f"{why} (log: {log})" + (f"\n{tail}" if tail else ""))

    url = base_url.rstrip("/") + "/healthz"
    took = _poll_get(url, lambda r: r.status_code == 200, timeout_s, poll_s, _exited(proc, fail))
    if took is None:
        raise fail(f"no /healthz 200 from {base_url} within {timeout_s:g} s")
    return took


def _call(
    method: str,
    base_url: str,
    path: str,
    timeout: float,
    api_key: str,
    verify: Any,
    **kwargs: Any,
) -> tuple[int, Any, str]:
    """One request to the service: (status, JSON body, url); a one-line error when there is no
    answer or the answer is not JSON."""
    import httpx

    url = base_url.rstrip("/") + path
    headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
    if isinstance(verify, str):
        import ssl

        verify = ssl.create_default_context(cafile=verify)
    try:
        r = httpx.request(method, url, timeout=timeout, headers=headers, verify=verify, **kwargs)
    except httpx.ConnectError:
        raise UavflError(
            f"cannot reach the planning service at {base_url}: is `uavfl serve` running there?"
        ) from None
    except httpx.TimeoutException:
        raise UavflError(
            f"the planning service at {base_url} did not answer within {timeout:g} s"
        ) from None
    except httpx.HTTPError as err:
        raise UavflError(f"request to {url} failed: {err}") from None
    try:
        data = r.json()
    except ValueError:
        raise UavflError(
            f"{url} answered {r.status_code} with non-JSON content: is this a uavfl service?"
        ) from None
    return r.status_code, data, url


def _refused(status: int, data: Any, url: str, base_url: str, api_key: str) -> UavflError:
    """The one-line error for an answer other than 200 (and other than a plan's refusal)."""
    detail = data.get("detail") if isinstance(data, dict) else None
    if status == 422:
        return ConfigError(explain_refusal(detail))
    if status == 401:
        return ConfigError(
            f"{base_url} refused the request (401): "
            + ("wrong API key" if api_key else "give the service's API key (--api-key-file)")
        )
    if status == 413:
        return ConfigError(f"{url}: the request body is too large (413)")
    if status == 503:
        msg = detail.get("message", data) if isinstance(detail, dict) else data
        return ModelUnavailable(f"the service has no model yet: {msg}")
    return UavflError(f"{url} answered {status}: {str(data)[:300]}")


def request_plan(
    base_url: str,
    body: dict[str, Any],
    timeout: float = 60.0,
    api_key: str = "",
    verify: Any = True,
) -> dict[str, Any]:
    """POST /plan; the answer on 200, else the one-line error that says what to do.

    `api_key`: sent as `Authorization: Bearer KEY`; `verify`: a CA bundle file for HTTPS (True:
    the system's)."""
    status, data, url = _call("POST", base_url, "/plan", timeout, api_key, verify, json=body)
    detail = data.get("detail") if isinstance(data, dict) else None
    if status == 200:
        return dict(data)
    if status in (409, 422) and isinstance(detail, dict) and "reason" in detail:
        refusal = PlanFailure(
            str(detail["reason"]), explain_refusal(detail), detail.get("min_feasible_p0")
        )
        refusal.detail = json.dumps(data, indent=2)
        raise refusal
    raise _refused(status, data, url, base_url, api_key)


def request_map(
    base_url: str,
    step_m: float,
    timeout: float = 60.0,
    api_key: str = "",
    verify: Any = True,
) -> dict[str, Any]:
    """GET /map at step_m (JSON): the served model's predicted outage on the grid of cell
    centres, as the service computes it; else the one-line error that says what to do."""
    status, data, url = _call(
        "GET", base_url, "/map", timeout, api_key, verify, params={"step_m": step_m}
    )
    if status == 200:
        return dict(data)
    raise _refused(status, data, url, base_url, api_key)


def plan_table(data: dict[str, Any], title: str) -> Any:
    """A rich Table of a /plan answer."""
    from rich.table import Table

    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    wp = data["waypoints"]
    conf = data.get("confidence")
    rows = [
        ("waypoints", str(len(wp))),
        ("path length", f"{data['length_m']:.1f} m"),
        ("flight time", f"{data['flight_time_s']:.1f} s ({data['flight_time_s'] / 60:.1f} min)"),
        ("confidence", "off (predicted outage)" if conf is None else f"{conf:g}"),
        ("max predicted outage", f"{data['max_outage']:.4f}"),
        ("max bound", "-" if data.get("max_bound") is None else f"{data['max_bound']:.4f}"),
        ("expected outage time", f"{data.get('expected_outage_time_s', float('nan')):.1f} s"),
        ("longest step", f"{data['max_step_m']:.2f} m"),
        ("mode", str(data["mode"])),
        ("iterations", str(data["iterations"])),
        ("planning time", f"{data['planning_ms']:.1f} ms"),
        ("model", f"{data['model']['version']} (round {data['model']['round']})"),
        ("first waypoints", ", ".join(f"({x:.0f}, {y:.0f})" for x, y in wp[:3])),
        ("last waypoints", ", ".join(f"({x:.0f}, {y:.0f})" for x, y in wp[-3:])),
    ]
    for k, v in rows:
        table.add_row(k, v)
    return table


def waypoint_table(data: dict[str, Any], rows: int = 12) -> Any:
    """Waypoints with their predicted outage and bound: the first and last rows/2, and the
    waypoint where the bound (or the outage) is largest."""
    from rich.table import Table

    wp = data["waypoints"]
    out = data["outage"]
    bound = data.get("bound")
    key = bound if bound is not None else out
    worst = max(range(len(wp)), key=lambda i: key[i])
    keep = sorted({*range(min(rows // 2, len(wp))), *range(max(0, len(wp) - rows // 2), len(wp))})
    if worst not in keep:
        keep = sorted([*keep, worst])
    table = Table(title=f"waypoints ({len(wp)}; largest {'bound' if bound else 'outage'} marked)")
    for col in ("#", "x (m)", "y (m)", "predicted outage", "bound"):
        table.add_column(col, justify="right")
    prev = -1
    for i in keep:
        if i != prev + 1:
            table.add_row("...", "", "", "", "")
        b = "-" if bound is None else f"{bound[i]:.4f}"
        mark = " *" if i == worst else ""
        table.add_row(f"{i}{mark}", f"{wp[i][0]:.1f}", f"{wp[i][1]:.1f}", f"{out[i]:.4f}", b)
        prev = i
    return table
