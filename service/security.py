"""The optional API key: an X-API-Key header compared in constant time, on every route but health."""

from __future__ import annotations

import hmac
import json

from starlette.types import ASGIApp, Receive, Scope, Send

HEADER = b"x-api-key"
OPEN_PATHS = frozenset({"/healthz", "/readyz"})
POLICY_VIOLATION = 1008  # WebSocket close code


class APIKeyMiddleware:
    def __init__(self, app: ASGIApp, api_key: str) -> None:
        self.app = app
        self.key = api_key.encode()

    def _allowed(self, scope: Scope) -> bool:
        given = dict(scope.get("headers", [])).get(HEADER, b"")
        return hmac.compare_digest(given, self.key)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or scope["path"] in OPEN_PATHS or self._allowed(scope):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": POLICY_VIOLATION, "reason": "missing or wrong X-API-Key"})
            return
        body = json.dumps({"detail": "missing or wrong API key: send it in the X-API-Key header"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 401,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"www-authenticate", b"X-API-Key"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
