"""Content negotiation: msgpack or JSON request bodies, msgpack or JSON answers, through one codec.

FastAPI parses a body only when its content type is JSON; `WireRoute` decodes an `application/msgpack` body
with the shared codec and hands FastAPI the decoded object, so every endpoint keeps its typed pydantic body
(and its OpenAPI schema) whichever way the bytes came.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from bfm_client import codec
from fastapi import Request, Response
from fastapi.routing import APIRoute

from service.errors import ServiceError


def is_msgpack(content_type: str | None) -> bool:
    return bool(content_type) and content_type.split(";")[0].strip().lower() == codec.MSGPACK


def wants_msgpack(request: Request) -> bool:
    return codec.MSGPACK in request.headers.get("accept", "").lower()


async def _decoded(request: Request) -> Request:
    body = await request.body()
    try:
        payload = codec.unpackb(body) if body else None
    except ValueError as error:
        raise ServiceError(400, str(error)) from None
    headers = [(k, v) for k, v in request.scope["headers"] if k != b"content-type"]
    scope = {**request.scope, "headers": [*headers, (b"content-type", codec.JSON.encode())]}
    decoded = Request(scope, request.receive)
    decoded._body = body  # starlette caches these two; FastAPI then reads the object, not the bytes
    if payload is not None:
        decoded._json = payload
    return decoded


class WireRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def wire_handler(request: Request) -> Response:
            if is_msgpack(request.headers.get("content-type")):
                request = await _decoded(request)
            return await handler(request)

        return wire_handler


def encode(payload: Any, msgpack: bool) -> bytes:
    if msgpack:
        return codec.packb(payload)
    return json.dumps(codec.to_jsonable(payload), allow_nan=False, separators=(",", ":")).encode()


def respond(request: Request, payload: dict[str, Any], status: int = 200) -> Response:
    """Answer in msgpack (numpy arrays as raw buffers) if the client accepts it, else JSON."""
    msgpack = wants_msgpack(request)
    return Response(encode(payload, msgpack), status_code=status, media_type=codec.MSGPACK if msgpack else codec.JSON)
