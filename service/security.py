"""Request-level safety: the optional API key (constant-time, every route but health and the page's files) and
the body size cap."""

from __future__ import annotations

import hmac
import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

HEADER = b"x-api-key"
OPEN_PATHS = frozenset({"/healthz", "/readyz"})
OPEN_PAGES = ("/playground", "/playground/")  # the page's static files: public code, no data (its calls need the key)
POLICY_VIOLATION = 1008  # WebSocket close code


async def _send_json(send: Send, status: int, detail: str, extra_headers: tuple = ()) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *extra_headers]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def route_path(scope: Scope) -> str:
    """The path below the app's mount point: `path` includes `root_path` (e.g. a Ray Serve route prefix)."""
    path, root = scope.get("path", ""), scope.get("root_path", "")
    return path[len(root) :] if root and path.startswith(root) else path


class APIKeyMiddleware:
    def __init__(self, app: ASGIApp, api_key: str) -> None:
        self.app = app
        self.key = api_key.encode()

    def _allowed(self, scope: Scope) -> bool:
        given = dict(scope.get("headers", [])).get(HEADER, b"")
        return hmac.compare_digest(given, self.key)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = route_path(scope)
        public = path in OPEN_PATHS or path == OPEN_PAGES[0] or path.startswith(OPEN_PAGES[1])
        if scope["type"] not in ("http", "websocket") or public or self._allowed(scope):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": POLICY_VIOLATION, "reason": "missing or wrong X-API-Key"})
            return
        detail = "missing or wrong API key: send it in the X-API-Key header"
        await _send_json(send, 401, detail, ((b"www-authenticate", b"X-API-Key"),))


class BodyLimitMiddleware:
    """413 for a body over `limit` bytes: at once from Content-Length, or as soon as a chunked body passes it.

    (Starlette's own limiter answers in plain text; every error of this API is JSON.)
    """

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit
        self.detail = f"request body over {limit} bytes (the server's max_body_bytes): send fewer rows per request"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers", [])).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.limit:
            await _send_json(send, 413, self.detail)
            return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.limit:
                raise HTTPException(413, self.detail)  # FastAPI re-raises it from its body read: a JSON 413
            return message

        await self.app(scope, limited_receive, send)
