"""The service's outer ASGI layer: 405 with `Allow`, the API key (401), the body bound (413)."""

from __future__ import annotations

import hmac
import json
from typing import Any


class Guard:
    """ASGI middleware, before any parsing: 405 with `Allow` on API paths, the API key (401),
    and the body size bound (413, from Content-Length or while the body streams in)."""

    def __init__(
        self,
        app: Any,
        allow: dict[str, str],
        protected: frozenset[str],
        api_key: str,
        max_body: int,
    ) -> None:
        self.app = app
        self.allow = allow
        self.protected = protected
        self.key = f"Bearer {api_key}".encode() if api_key else b""
        self.max_body = max_body

    @staticmethod
    async def _send_json(
        send: Any,
        status: int,
        body: Any,
        headers: list[tuple[bytes, bytes]] = (),  # type: ignore[assignment]
    ) -> None:
        payload = json.dumps(body).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(payload)).encode()),
                    *headers,
                ],
            }
        )
        await send({"type": "http.response.body", "body": payload})

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        """Method, API key, body size, then the app, in that order for every request. One pure
        ASGI method on purpose (~85 lines): it reads the body once, counting as it goes, and a
        BaseHTTPMiddleware or a call per check would cost every request (docs/design/)."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path, method = scope["path"], scope["method"]
        allowed = self.allow.get(path)
        if allowed is not None and method not in allowed.split(", "):
            await self._send_json(
                send, 405, {"detail": "Method Not Allowed"}, [(b"allow", allowed.encode())]
            )
            return
        headers = dict(scope.get("headers") or [])
        if path in self.protected:
            got = headers.get(b"authorization", b"")
            if not hmac.compare_digest(got, self.key):
                await self._send_json(
                    send,
                    401,
                    {
                        "detail": {
                            "reason": "unauthorized",
                            "message": "this service needs its API key: send "
                            "'Authorization: Bearer KEY'"
                            + (" (the key given is wrong)" if got else ""),
                        }
                    },
                    [(b"www-authenticate", b"Bearer")],
                )
                return
        started = False

        async def tracked(msg: Any) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
                if msg["status"] == 405:  # from the static pages: say what they allow
                    hs = list(msg.get("headers") or [])
                    if not any(k.lower() == b"allow" for k, _ in hs):
                        hs.append((b"allow", b"GET, HEAD"))
                    msg = {**msg, "headers": hs}
            await send(msg)

        if method not in ("POST", "PUT", "PATCH"):
            await self.app(scope, receive, tracked)
            return
        limit = self.max_body
        too_large = {
            "detail": {
                "reason": "body_too_large",
                "message": f"request body over the limit of {limit} bytes (max_body_bytes); "
                "send fewer points per request",
            }
        }
        try:
            declared = int(headers.get(b"content-length", b"0"))
        except ValueError:
            declared = 0
        if declared > limit:
            await self._send_json(send, 413, too_large)
            return
        # Read the body here (it is bounded), so an oversized one is refused whatever reads it.
        chunks: list[bytes] = []
        seen = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":  # the client went away
                return
            chunk = msg.get("body", b"")
            seen += len(chunk)
            if seen > limit:
                await self._send_json(send, 413, too_large)
                return
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Any:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, tracked)
