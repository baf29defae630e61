"""`python -m uavfl.server.superlink ARGS`: Flower's `flower-superlink ARGS`, with each of its
HTTP middlewares that acts on one API only kept to that API's paths.

Flower 1.42.0 builds the SuperLink's FastAPI app with eight Starlette `BaseHTTPMiddleware`
layers (flwr/superlink/main.py `_get_middleware`), and every request passes all eight. Four act
on Control API paths only (`/v1/control/...`: sensitive-response headers, account
authentication, the license check, Control event logs) and two on Fleet API paths only
(`/v1/fleet/...`: SuperNode authentication, Fleet event logs, the latter only with an event-log
plugin); on any other path each is a plain `await call_next(request)`. Such a pass-through
still costs its anyio task group and memory streams: ~0.4 ms of CPU a layer a request on this
machine (bench/superlink_http.py), and a demo round is ~230 requests (docs/bench/fl_scale.txt),
most of them the Fleet and Runtime APIs' object pulls and pushes. py-spy found the SuperLink in
`BaseHTTPMiddleware` code in two thirds of its busy samples.

`scoped_middleware` wraps each of those six in `PathGate`, a pure-ASGI middleware that hands a
request to the wrapped one only when the wrapped one would act on it (its path prefix, and for
an event-log middleware a plugin set on the app's state) and straight to the inner app
otherwise. On their own paths they run unchanged, in Flower's order. The error translator and
the protobuf translation, which act on every request, are left as they are. Every Flower name
this takes comes through common/flower_compat.py: under a Flower release uavfl was not tested
on, `main` runs Flower's own `flower-superlink` untouched (one warning line), and the launcher
starts that executable directly (`superlink_command`). When `_get_middleware` returns classes
other than the eight known ones, nothing is changed either.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

from uavfl.common import flower_compat as fc

# How uavfl starts its SuperLink (argv before flower-superlink's own flags).
SUPERLINK_CMD = (sys.executable, "-m", "uavfl.server.superlink")
CONTROL_PATHS = "/v1/control/"
FLEET_PATHS = "/v1/fleet/"
_MAIN = "flwr.superlink.main"

ASGIApp = Callable[..., Any]


class PathGate:
    """Pure ASGI: `middleware` (a Starlette middleware class and its options) runs for HTTP
    requests under `prefix` (and, with `state_attr`, only while the app's state has that
    attribute set); every other request goes to the inner app directly."""

    def __init__(
        self,
        app: ASGIApp,
        middleware: Any,
        prefix: str,
        state_attr: str | None = None,
    ) -> None:
        self.app = app
        cls, args, kwargs = middleware
        self.gated = cls(app, *args, **kwargs)
        self.prefix = prefix
        self.state_attr = state_attr

    def applies(self, scope: dict[str, Any]) -> bool:
        """Whether the wrapped middleware would act on this request (then it must see it)."""
        if scope["type"] != "http" or not scope["path"].startswith(self.prefix):
            return False  # BaseHTTPMiddleware passes non-HTTP scopes through as well
        if self.state_attr is None:
            return True
        app = scope.get("app")
        return app is None or getattr(app.state, self.state_attr, None) is not None

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if self.applies(scope):
            await self.gated(scope, receive, send)
        else:
            await self.app(scope, receive, send)


def _gates() -> dict[type, tuple[str, str | None]]:
    """Flower 1.42.0's one-API middlewares: class -> (path prefix, app-state attribute that
    must be set for it to act). Each one's `dispatch` returns `await call_next(request)` at
    once on any path outside its prefix (and the event-log ones also when their plugin is
    None), as read in flwr/superlink/routers/{control,fleet}/middlewares.py and node_auth.py."""
    return {
        fc.ControlSensitiveResponseMiddleware: (CONTROL_PATHS, None),
        fc.ControlAuthenticationMiddleware: (CONTROL_PATHS, None),
        fc.ControlLicenseMiddleware: (CONTROL_PATHS, None),
        fc.ControlEventLogMiddleware: (CONTROL_PATHS, "control_event_log_plugin"),
        fc.NodeAuthMiddleware: (FLEET_PATHS, None),
        fc.FleetEventLogMiddleware: (FLEET_PATHS, "fleet_event_log_plugin"),
    }


def _known_stack(middleware: list[Any]) -> bool:
    """Whether `middleware` is Flower 1.42.0's list: its six one-API classes, plus the two
    that act on every request (the error translator and the protobuf translation)."""
    from starlette.middleware.base import BaseHTTPMiddleware

    gates = _gates()
    classes = [m.cls for m in middleware]
    return (
        len(classes) == 8
        and set(classes) == {*gates, BaseHTTPMiddleware, fc.ProtobufTranslationMiddleware}
        and classes.count(BaseHTTPMiddleware) == 1
    )


def scoped_middleware(middleware: list[Any]) -> list[Any]:
    """Flower's middleware list with each one-API middleware wrapped in a PathGate, in the same
    order; any other list unchanged."""
    from starlette.middleware import Middleware

    if not _known_stack(middleware):
        return middleware
    gates = _gates()
    out = []
    for m in middleware:
        if m.cls in gates:
            prefix, attr = gates[m.cls]
            out.append(Middleware(PathGate, middleware=m, prefix=prefix, state_attr=attr))
        else:
            out.append(m)
    return out


def _scope() -> Callable[[], list[Any]]:
    """Make Flower's app factory (flwr/superlink/main.py) use the scoped list; returns the
    original `_get_middleware`, to put back."""
    return fc.patch(_MAIN, "_get_middleware", lambda flower_list: _scoped(flower_list))


def _scoped(flower_list: Callable[[], list[Any]]) -> Callable[[], list[Any]]:
    return lambda: scoped_middleware(flower_list())


def flower_and_scoped_apps() -> tuple[Any, Any]:
    """The SuperLink's FastAPI app twice: as Flower builds it and as uavfl's SuperLink does
    (for the equivalence test and bench/superlink_http.py)."""
    flower = fc.create_app()
    flower_list = _scope()
    try:
        scoped = fc.create_app()
    finally:
        fc.restore(_MAIN, "_get_middleware", flower_list)
    return flower, scoped


def superlink_command() -> tuple[str, ...]:
    """How the launcher starts a SuperLink: uavfl's, or under an untested Flower Flower's own
    `flower-superlink` executable (argv before the SuperLink's flags)."""
    if fc.use_public_path():
        from uavfl.common.flower import flower_bin

        return (flower_bin("flower-superlink"),)
    return SUPERLINK_CMD


def main(argv: list[str] | None = None) -> None:
    """Run Flower's `flower-superlink` entry point with the scoped middleware; under an
    untested Flower, Flower's own executable in this process's place (os.execv)."""
    args = sys.argv[1:] if argv is None else argv
    if fc.use_public_path():
        from uavfl.common.flower import flower_bin

        exe = flower_bin("flower-superlink")
        os.execv(exe, [exe, *args])
    else:
        _scope()
        sys.argv = ["flower-superlink", *args]
        fc.flower_superlink()


if __name__ == "__main__":
    main()
