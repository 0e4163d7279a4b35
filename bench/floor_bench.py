"""One observation's round trip against the wire's floor, as issue 13 defines it: a plain cross-process
WebSocket echo of the same message plus in-process `act` on one observation (what no served round trip can
beat: the bytes must cross, the model must run). In a tight loop the act's weights stay in the core's caches;
after a network round trip they do not, and the same act costs about twice as much (measured: 0.17 against
0.32-0.45 ms), so the floor is also given as one call that echoes and then acts. Measured: WS /act/stream
with a bare websockets client and through the SDK's `act_stream`, and POST /act from a minimal keep-alive
`http.client` client.

The echo server (bench/echo.py) is started here, next to the service, so that both are measured in the
same run on the same machine; calls take turns in rounds and each round's median call is kept.
"""

from __future__ import annotations

import http.client
import subprocess
import sys
import time

import numpy as np
import torch
from bfm_client import Client, codec
from websockets.sync.client import connect

import model
from bench.server import ROOT
from bench.timing import Rounds, median_call_seconds
from service.testing import free_port

START_TIMEOUT_S = 30


def _echo_server() -> tuple[subprocess.Popen, str]:
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "bench.echo", str(port)], cwd=ROOT)
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            connect(f"ws://127.0.0.1:{port}", compression=None).close()
            return process, f"ws://127.0.0.1:{port}"
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                process.kill()
                raise RuntimeError("the echo server did not start") from None
            time.sleep(0.05)


def wire_floor(bfm: model.BFM, url: str, calls: int, rounds: int) -> dict:
    obs, z = np.zeros(bfm.obs_dim, np.float32), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()[0]
    frame = codec.packb({"obs": obs})  # what a closed loop sends once z is set
    body = codec.packb({"obs": obs, "z": z})
    headers = {"Content-Type": codec.MSGPACK, "Accept": codec.MSGPACK}
    host, port = url.removeprefix("http://").split(":")
    echo_process, echo_url = _echo_server()
    try:
        with (
            connect(echo_url, compression=None) as echo,
            connect(url.replace("http", "ws") + "/act/stream", compression=None) as stream,
            Client(url) as client,
            client.act_stream(z) as sdk_stream,
        ):
            stream.send(codec.packb({"obs": obs, "z": z}))
            stream.recv()
            sdk_stream.send(obs)  # z goes with the first frame
            keep_alive = http.client.HTTPConnection(host, int(port))

            def echo_call() -> None:
                echo.send(frame)
                echo.recv()

            def stream_call() -> None:
                stream.send(frame)
                codec.unpackb(stream.recv())

            def echo_then_act() -> None:  # the act timed as a served one runs: right after bytes crossed
                echo_call()
                bfm.act(obs, z).numpy()

            def http_call() -> None:
                keep_alive.request("POST", "/act", body=body, headers=headers)
                answer = keep_alive.getresponse()
                codec.unpackb(answer.read())

            times = Rounds.timed(
                {
                    "echo": echo_call,
                    "in_process": lambda: bfm.act(obs, z).numpy(),
                    "echo_then_act": echo_then_act,
                    "ws_act_stream": stream_call,
                    "sdk_act_stream": lambda: sdk_stream.send(obs),
                    "http_client_act": http_call,
                },
                calls,
                rounds,
                per_call=median_call_seconds,
            )
            keep_alive.close()
    finally:
        echo_process.terminate()
        echo_process.wait(timeout=10)
    floor = Rounds({**times.samples, "floor": list(np.add(times.samples["echo"], times.samples["in_process"]))})
    return {
        "figures": {f"{name}_ms": 1e3 * floor.median(name) for name in floor.samples},
        "ratios": [
            floor.ratio("ws_act_stream", "floor", "WS /act/stream round trip, bare client / (echo + in-process act)"),
            floor.ratio(
                "sdk_act_stream", "floor", "WS /act/stream round trip, SDK act_stream / (echo + in-process act)"
            ),
            floor.ratio("http_client_act", "floor", "POST /act from keep-alive http.client / (echo + in-process act)"),
            floor.ratio("ws_act_stream", "echo", "WS /act/stream round trip, bare client / the echo alone"),
            floor.ratio(
                "ws_act_stream",
                "echo_then_act",
                "WS /act/stream round trip, bare client / (an echo, then act, in one call)",
            ),
        ],
        "samples": floor.samples,
    }
