"""The service's error answers: 503 without a model, 409 refusals, 422 for any invalid request."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from uavfl.common.errors import ModelUnavailable, PlanFailure


def clean_errors(errors: Any) -> list[dict[str, Any]]:
    """Validation errors as {loc, field, msg, type}: the default handler echoes the input back,
    which breaks on NaN/inf (not JSON), so name the field and say why, nothing else."""
    out = []
    for e in errors:
        loc = [x if isinstance(x, int | str) else str(x) for x in e.get("loc", ())]
        field = (
            ".".join(str(x) for x in loc[1:])
            if loc and loc[0] in ("body", "query")
            else ".".join(map(str, loc))
        )
        out.append(
            {
                "loc": loc,
                "field": field,
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
        )
    return out


def add_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn the service's exceptions into its documented answers."""

    @app.exception_handler(ModelUnavailable)
    async def _no_model(_: Request, exc: ModelUnavailable) -> JSONResponse:
        return JSONResponse(
            status_code=503, content={"detail": {"reason": "no_model", "message": str(exc)}}
        )

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": clean_errors(exc.errors())})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 400:  # a body FastAPI could not even decode: invalid like the rest
            issue = {"loc": ["body"], "field": "", "msg": str(exc.detail), "type": "json_invalid"}
            return JSONResponse(status_code=422, content={"detail": [issue]})
        return await http_exception_handler(request, exc)

    @app.exception_handler(PlanFailure)
    async def _failure(_: Request, exc: PlanFailure) -> JSONResponse:
        return JSONResponse(status_code=409, content={"detail": exc.to_dict()})
