"""CPU per request of the SuperLink's HTTP stack: Flower's middleware list vs uavfl's scoped one.

Builds Flower's SuperLink FastAPI app twice in this process (flwr/superlink/main.py
`create_app`): once with Flower's own middleware, once with server/superlink.py's
`scoped_middleware`, and sends the same requests to both in turn over ASGI (no sockets, so
the numbers are the app's own CPU: middleware, routing, protobuf, handler). The requests are
the API kinds a round is made of: a Runtime API request (the ServerApp's and SuperExec's
calls), a Fleet API request (a SuperNode's), a Control API request (the `flwr` CLI's), and
the health check. The Runtime and Fleet ones carry no valid token or node signature, so their
handlers answer 401 at once: what is measured is the cost of getting there, which is what the
middleware adds to every request. Prints a table with the ratio scoped / Flower per kind,
measured interleaved in the same run. Usage: python -m bench.superlink_http [--requests 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time
import warnings
from typing import Any

from bench import report

KINDS = (
    ("runtime pull-object", "POST", "/v1/runtime/pull-object"),
    ("fleet pull-object", "POST", "/v1/fleet/pull-object"),
    ("control list-runs", "POST", "/v1/control/list-runs"),
    ("health", "GET", "/health"),
)


async def _request(app: Any, method: str, path: str) -> int:
    """One request through the app over ASGI; returns the response status."""
    status = 0

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict[str, Any]) -> None:
        nonlocal status
        if message["type"] == "http.response.start":
            status = message["status"]

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": method,
        "path": path,
        "raw_path": path.encode(),
        "root_path": "",
        "scheme": "http",
        "query_string": b"",
        "headers": [(b"host", b"127.0.0.1"), (b"content-type", b"application/protobuf")],
        "client": ("127.0.0.1", 50000),
        "server": ("127.0.0.1", 8000),
        "state": {},
    }
    await app(scope, receive, send)
    return status


async def _time(app: Any, method: str, path: str, n: int) -> float:
    """CPU microseconds per request, over n requests."""
    t = time.process_time()
    for _ in range(n):
        await _request(app, method, path)
    return (time.process_time() - t) / n * 1e6


async def _run(requests: int, repeats: int) -> list[tuple[str, int, float, float]]:
    import logging

    logging.disable(logging.CRITICAL)  # the handlers' 401s log a line each
    from uavfl.server.superlink import flower_and_scoped_apps

    flower, scoped = flower_and_scoped_apps()
    rows = []
    for name, method, path in KINDS:
        s_flower, s_scoped = (
            await _request(flower, method, path),
            await _request(scoped, method, path),
        )
        assert s_flower == s_scoped, (name, s_flower, s_scoped)
        a, b = [], []
        for _ in range(repeats):  # interleaved, so drift in the machine's speed hits both
            a.append(await _time(flower, method, path, requests // repeats))
            b.append(await _time(scoped, method, path, requests // repeats))
        rows.append((name, s_flower, statistics.median(a), statistics.median(b)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=2000, help="requests per kind and app")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved batches per kind")
    report.add_out_option(ap)
    args = ap.parse_args()
    report.start(args.out)
    warnings.filterwarnings("ignore")
    rows = asyncio.run(_run(args.requests, args.repeats))
    print("| request (status) | Flower's middleware, us CPU | scoped, us CPU | ratio |")
    print("|---|---|---|---|")
    for name, status, a, b in rows:
        print(f"| {name} ({status}) | {a:.0f} | {b:.0f} | {b / a:.2f} |")


if __name__ == "__main__":
    main()
