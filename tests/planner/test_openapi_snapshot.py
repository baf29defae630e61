"""The OpenAPI document is the one recorded: a route refactor must not move a path, a status,
a limit or a schema. Regenerate after an intended API change with
`.venv/bin/python -m tests.planner.test_openapi_snapshot` and review the diff."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from uavfl.planner.service import create_app
from uavfl.planner.settings import Settings

SNAPSHOT = Path(__file__).parent / "data" / "openapi_keyed.json"
# A key, and limits other than the defaults, so that both reach the document.
SETTINGS = {
    "model": "/nonexistent/model-folder",
    "api_key": "snapshot-key",
    "max_body_bytes": 4096,
    "max_batch": 50,
    "max_budget_s": 5.0,
    "max_map_points": 1000,
    "scenario": "city-18",
    "warm_up": False,
}


def current() -> dict[str, Any]:
    return create_app(Settings(**SETTINGS)).openapi()  # type: ignore[arg-type]


def test_the_openapi_document_is_the_recorded_one() -> None:
    doc, recorded = current(), json.loads(SNAPSHOT.read_text())
    assert list(doc["paths"]) == list(recorded["paths"])
    for path, ops in recorded["paths"].items():
        assert doc["paths"][path] == ops, path
    assert doc["components"] == recorded["components"]
    assert doc == recorded


if __name__ == "__main__":
    SNAPSHOT.write_text(json.dumps(current(), indent=1) + "\n")
    sys.exit(0)
