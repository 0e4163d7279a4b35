"""`python -m bench.echo PORT`: a plain WebSocket echo server, the floor a WebSocket round trip cannot beat.

Run as its own process, like the service, so that the floor crosses a process boundary as /act/stream does.
"""

from __future__ import annotations

import asyncio
import sys

from websockets.asyncio.server import serve


async def _echo(connection) -> None:
    async for message in connection:
        await connection.send(message)


async def main(port: int) -> None:
    async with serve(_echo, "127.0.0.1", port, compression=None):
        await asyncio.Future()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1])))
