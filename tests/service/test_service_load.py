"""A bounded load test: 16 concurrent clients on every kind of route, no errors, no growth in threads or fds."""

from __future__ import annotations

import json
import os
import threading
import time

import httpx
import numpy as np
from bfm_client import codec
from websockets.sync.client import connect

DURATION_S = 12.0
CLIENTS = 16
OBS = np.zeros((4, 67), np.float32)
Z = np.ones(16, np.float32)


def process_resources() -> tuple[int, int]:
    return len(os.listdir("/proc/self/task")), len(os.listdir("/proc/self/fd"))


def thread_names() -> list[str]:
    names = []
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/comm") as comm:
                names.append(comm.read().strip())
        except OSError:
            pass
    return sorted(names)


def _act_json(c: httpx.Client) -> bool:
    return c.post("/act", json={"obs": OBS.tolist(), "z": Z.tolist()}).status_code == 200


def _act_msgpack(c: httpx.Client) -> bool:
    answer = c.post(
        "/act",
        content=codec.packb({"obs": OBS, "z": Z}),
        headers={"content-type": codec.MSGPACK, "accept": codec.MSGPACK},
    )
    return answer.status_code == 200 and codec.unpackb(answer.content)["action"].shape == (4, 21)


def _reward(c: httpx.Client) -> bool:
    return c.post("/infer/reward", json={"reward": "walk", "num_samples": 200, "seed": 1}).status_code == 200


def _rollout(c: httpx.Client, n: int) -> bool:
    if n % 4 == 3:
        answer = c.post("/rollout", json={"z": Z.tolist(), "steps": 10, "format": "rrd"})
        return answer.status_code == 200 and len(answer.content) > 0
    answer = c.post("/rollout", json={"reward": "stand", "steps": 20})
    return answer.status_code == 200 and json.loads(answer.text.splitlines()[-1])["status"] == "done"


def run_load(url: str, duration: float) -> tuple[int, list[str]]:
    stop = time.monotonic() + duration
    done, errors, lock = [0], [], threading.Lock()

    def http_client(kind: int) -> None:
        with httpx.Client(base_url=url, timeout=30) as c:
            n = 0
            while time.monotonic() < stop:
                try:
                    if kind < 2:
                        ok = _rollout(c, n)  # two rollout clients: the pool has two workers
                    elif kind == 2:
                        ok = _reward(c)
                    else:
                        ok = (_act_json if kind % 2 else _act_msgpack)(c)
                except httpx.HTTPError as error:
                    ok = False
                    with lock:
                        errors.append(f"client {kind}: {error!r}")
                with lock:
                    done[0] += 1
                    if not ok:
                        errors.append(f"client {kind}: request {n} failed")
                n += 1

    def ws_client() -> None:
        with connect(url.replace("http", "ws") + "/act/stream") as ws:
            ws.send(codec.packb({"obs": OBS[0], "z": Z}))
            while time.monotonic() < stop:
                reply = codec.unpackb(ws.recv())
                with lock:
                    done[0] += 1
                    if "action" not in reply:
                        errors.append(f"ws: {reply}")
                ws.send(codec.packb({"obs": OBS[0]}))
            ws.recv()

    threads = [threading.Thread(target=http_client, args=(k,)) for k in range(CLIENTS - 1)]
    threads.append(threading.Thread(target=ws_client))
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=duration + 60)
    return done[0], errors


def test_sixteen_clients_no_errors_no_resource_growth(server):
    # Warm-up: lazily started workers, pools and the recorder's blueprint stream reach their steady size.
    run_load(server.url, 1.5)
    httpx.post(f"{server.url}/rollout", json={"z": Z.tolist(), "steps": 2, "format": "rrd"}, timeout=30)
    time.sleep(0.5)
    threads_before, fds_before = process_resources()
    names_before = thread_names()
    requests, errors = run_load(server.url, DURATION_S)
    assert not errors, errors[:10]
    assert requests > 200
    deadline = time.monotonic() + 5
    while process_resources() > (threads_before, fds_before) and time.monotonic() < deadline:
        time.sleep(0.1)  # closed connections and finished handlers settle
    threads_after, fds_after = process_resources()
    assert threads_after <= threads_before, (names_before, thread_names())
    assert fds_after <= fds_before, (fds_before, fds_after)
