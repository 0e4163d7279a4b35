"""A minimal keep-alive HTTP/1.1 client on asyncio streams (as wrk would be): the load generators' transport.

httpx's own per-request cost (~1 ms) would otherwise cap the load below what the server can take and hide
what the server changes; this one writes a prepared request and reads the head and a Content-Length body.
"""

from __future__ import annotations

import asyncio
import json
import re

from bfm_client import codec

_LENGTH = re.compile(rb"content-length:\s*(\d+)", re.IGNORECASE)


def request(port: int, path: str, body: bytes, content_type: str = codec.MSGPACK) -> bytes:
    """The bytes of one POST, to send as many times as wanted on one connection."""
    head = (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: {content_type}\r\n"
        f"Accept: {content_type}\r\nContent-Length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


def json_request(port: int, path: str, payload: dict) -> bytes:
    return request(port, path, json.dumps(payload).encode(), codec.JSON)


class Connection:
    """One keep-alive connection; `call` sends a prepared request and returns the body of a 200 answer."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, port: int) -> Connection:
        return cls(*await asyncio.open_connection("127.0.0.1", port))

    async def call(self, prepared: bytes) -> bytes:
        self.writer.write(prepared)
        head = await self.reader.readuntil(b"\r\n\r\n")
        body = await self.reader.readexactly(int(_LENGTH.search(head).group(1)))
        if not head.startswith(b"HTTP/1.1 200"):
            raise RuntimeError(f"answered {head.splitlines()[0]!r}: {body[:200]!r}")
        return body

    def close(self) -> None:
        self.writer.close()
