"""Locust users for bench/load.py: a mix of short and long plans, infeasible pairs, /outage batches.

The queries come from the JSON file in $UAVFL_LOAD_QUERIES (written by bench/load.py from the
served model); $UAVFL_API_KEY, when set, is sent as a bearer token. A refusal (409 with a
`reason`) is the right answer to an infeasible pair, so it counts as a success there.
"""

from __future__ import annotations

import json
import random

from locust import FastHttpUser, task
from locust.exception import StopUser

from uavfl.common import env

with open(env.load_queries()) as fh:
    Q = json.load(fh)
KEY = env.api_key()
HEADERS = {"Authorization": f"Bearer {KEY}"} if KEY else {}
WEIGHTS = Q["weights"]


class Caller(FastHttpUser):
    """One caller: back-to-back requests (no think time), the mix set by the task weights."""

    def on_start(self) -> None:
        self.rng = random.Random()
        if not Q["short"]:
            raise StopUser

    def _plan(self, name: str, q: dict, ok: tuple[int, ...]) -> None:  # type: ignore[type-arg]
        with self.client.post(
            "/plan", json=q, name=name, headers=HEADERS, catch_response=True
        ) as r:
            if r.status_code not in ok:
                r.failure(f"HTTP {r.status_code}: {r.text[:200]}")
            elif r.status_code == 409 and "reason" not in r.json().get("detail", {}):
                r.failure("409 without a reason")
            else:
                r.success()

    @task(WEIGHTS["short"])
    def short_plan(self) -> None:
        self._plan("plan short", self.rng.choice(Q["short"]), (200,))

    @task(WEIGHTS["long"])
    def long_plan(self) -> None:
        self._plan("plan long", self.rng.choice(Q["long"]), (200,))

    @task(WEIGHTS["infeasible"])
    def infeasible(self) -> None:
        self._plan("plan infeasible", self.rng.choice(Q["infeasible"]), (409,))

    @task(WEIGHTS["outage"])
    def outage(self) -> None:
        pts = self.rng.choice(Q["outage"])
        with self.client.post(
            "/outage", json={"points": pts, **Q.get("outage_extra", {})}, name="outage 100 pts",
            headers=HEADERS,
            catch_response=True,
        ) as r:  # fmt: skip
            if r.status_code != 200:
                r.failure(f"HTTP {r.status_code}: {r.text[:200]}")
