"""GET /healthz: 200 when a model is served, else 503 and why (public, no data in it)."""

from __future__ import annotations

import os

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from uavfl.planner.deps import StoreDep
from uavfl.planner.schemas import Health

router = APIRouter()


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
def healthz(store: StoreDep) -> JSONResponse:
    """200 when a model is served (plans can be made), else 503 and why."""
    cur = store.current()
    body = Health(
        status="ok" if cur else "no_model",
        message=store.status_message(),
        model=cur.ref if cur else None,  # type: ignore[arg-type]
        last_error=store.last_error,
        worker_pid=os.getpid(),
    )
    return JSONResponse(status_code=200 if cur else 503, content=body.model_dump())
