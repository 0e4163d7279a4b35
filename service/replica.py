"""Which process answered: the `X-BFM-Replica` header on every HTTP response (uvicorn worker or Ray Serve replica)."""

from __future__ import annotations

import os
import socket

from starlette.types import ASGIApp, Message, Receive, Scope, Send

HEADER = b"x-bfm-replica"


def process_name() -> str:
    """`host:pid`: tells uvicorn workers (and machines behind a load balancer) apart."""
    return f"{socket.gethostname()}:{os.getpid()}"


class ReplicaHeaderMiddleware:
    """Adds `X-BFM-Replica: NAME` to every HTTP response, errors included, and to a WebSocket's handshake."""

    def __init__(self, app: ASGIApp, name: str) -> None:
        self.app = app
        self.header = (HEADER, name.encode())

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return

        async def named_send(message: Message) -> None:
            if message["type"] in ("http.response.start", "websocket.accept"):
                message["headers"] = [*message.get("headers", []), self.header]
            await send(message)

        await self.app(scope, receive, named_send)
