"""`python -m bench.least_server CHECKPOINT PORT`: the least server that acts, the service's reference.

A bare ASGI app under uvicorn (the same options as the service's) that answers POST /act and WS /act/stream
msgpack frames with no routing, middleware, validation or batching: decode, `act_unchecked`, encode. What the
service costs beyond it is what its own layers cost; what this costs beyond the wire floor is the forward pass
run between network round trips, where it is slower than in a tight loop.
"""

from __future__ import annotations

import sys

import numpy as np
import torch
import uvicorn
from bfm_client import codec

import model
from service.settings import Settings, uvicorn_options


def _act(bfm: model.BFM, obs: np.ndarray, z: np.ndarray) -> bytes:
    return codec.packb({"action": bfm.act_unchecked(obs[None], z[None]).numpy()[0]})


def make_app(bfm: model.BFM):
    async def http(receive, send) -> None:
        body = b""
        while True:
            message = await receive()
            body += message.get("body", b"")
            if not message.get("more_body"):
                break
        payload = codec.unpackb(body)
        answer = _act(bfm, payload["obs"], payload["z"])
        headers = [(b"content-type", codec.MSGPACK.encode()), (b"content-length", str(len(answer)).encode())]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": answer})

    async def websocket(receive, send) -> None:
        z = None
        while True:
            message = await receive()
            if message["type"] == "websocket.connect":
                await send({"type": "websocket.accept"})
            elif message["type"] == "websocket.receive":
                payload = codec.unpackb(message["bytes"])
                z = payload.get("z", z)  # z once, as the service's stream keeps it
                await send({"type": "websocket.send", "bytes": _act(bfm, payload["obs"], z)})
            else:
                return

    async def app(scope, receive, send) -> None:
        if scope["type"] == "http":
            await http(receive, send)
        elif scope["type"] == "websocket":
            await websocket(receive, send)

    return app


if __name__ == "__main__":
    torch.set_num_threads(1)  # as the service serves
    checkpoint, port = sys.argv[1], int(sys.argv[2])
    options = uvicorn_options(Settings(port=port, log_level="warning"))
    uvicorn.run(make_app(model.load(checkpoint)), lifespan="off", **options)
