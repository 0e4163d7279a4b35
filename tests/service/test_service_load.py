"""A bounded load test: 16 concurrent clients on every kind of route, no errors, no growth in threads, fds or
memory, in the server's process and in each rollout worker process."""

from __future__ import annotations

import gc
import json
import os
import threading
import time
from collections.abc import Callable
from functools import partial

import httpx
import numpy as np
from bfm_client import codec
from service_helpers import default_settings
from websockets.sync.client import connect

from service.testing import serve_in_thread

CLIENTS = 16
# Requests per client, by kind: each takes ~10 s on a loaded 2-core machine (a rollout costs ~5 /act calls).
ROLLOUTS, REWARDS, ACTS, WS_FRAMES = 50, 350, 180, 200
OBS = np.zeros((4, 67), np.float32)
Z = np.ones(16, np.float32)


MEMORY_SLACK_MIB = 32.0  # allocator and import noise; a leak per request over the run is far above it


def process_resources(pid: int | str = "self") -> tuple[int, int]:
    return len(os.listdir(f"/proc/{pid}/task")), len(os.listdir(f"/proc/{pid}/fd"))


def resident_mib(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for process {pid}")


def thread_names() -> list[str]:
    names = []
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/comm") as comm:
                names.append(comm.read().strip())
        except OSError:
            pass
    return sorted(names)


def _act_json(c: httpx.Client, n: int) -> bool:
    return c.post("/act", json={"obs": OBS.tolist(), "z": Z.tolist()}).status_code == 200


def _act_msgpack(c: httpx.Client, n: int) -> bool:
    answer = c.post(
        "/act",
        content=codec.packb({"obs": OBS, "z": Z}),
        headers={"content-type": codec.MSGPACK, "accept": codec.MSGPACK},
    )
    return answer.status_code == 200 and codec.unpackb(answer.content)["action"].shape == (4, 21)


def _reward(c: httpx.Client, n: int) -> bool:
    return c.post("/infer/reward", json={"reward": "walk", "num_samples": 200, "seed": 1}).status_code == 200


def _rollout(c: httpx.Client, n: int) -> bool:
    if n % 4 == 3:
        answer = c.post("/rollout", json={"z": Z.tolist(), "steps": 10, "format": "rrd"})
        return answer.status_code == 200 and len(answer.content) > 0
    answer = c.post("/rollout", json={"reward": "stand", "steps": 20})
    return answer.status_code == 200 and json.loads(answer.text.splitlines()[-1])["status"] == "done"


def _http_client(url: str, call: Callable[[httpx.Client, int], bool], count: int) -> int:
    with httpx.Client(base_url=url, timeout=30) as c:
        for n in range(count):
            if not call(c, n):
                raise AssertionError(f"{call.__name__}: request {n} failed")
    return count


def _ws_client(url: str, count: int) -> int:
    with connect(url.replace("http", "ws") + "/act/stream") as ws:
        for n in range(count):
            ws.send(codec.packb({"obs": OBS[0], "z": Z} if n == 0 else {"obs": OBS[0]}))  # z is remembered
            reply = codec.unpackb(ws.recv(timeout=30))
            if "action" not in reply:
                raise AssertionError(f"ws frame {n}: {reply}")
    return count


def run_load(url: str, scale: float = 1.0) -> tuple[int, int, list[str]]:
    """16 clients at once, each making its own count of requests: (requests planned, answered, errors)."""
    jobs = [
        *[(ROLLOUTS, partial(_http_client, url, _rollout))] * 2,  # two rollout clients: the pool has two workers
        (REWARDS, partial(_http_client, url, _reward)),
        *[(ACTS, partial(_http_client, url, act)) for act in (_act_json, _act_msgpack) * 6],
        (WS_FRAMES, partial(_ws_client, url)),
    ]
    assert len(jobs) == CLIENTS
    counts = [max(1, int(count * scale)) for count, _ in jobs]
    answered, errors, lock = [0], [], threading.Lock()

    def client(index: int, job: Callable[[int], int], count: int) -> None:
        try:
            done = job(count)
        except Exception as error:  # noqa: BLE001 (any failure, not only httpx's: a dead thread must fail the test)
            done = 0
            with lock:
                errors.append(f"client {index}: {error!r}")
        with lock:
            answered[0] += done

    threads = [
        threading.Thread(target=client, args=(i, job, count))
        for i, ((_, job), count) in enumerate(zip(jobs, counts, strict=True))
    ]
    for t in threads:
        t.start()
    for i, t in enumerate(threads):
        t.join(timeout=300)
        if t.is_alive():
            errors.append(f"client {i} still running after 300 s")
    return sum(counts), answered[0], errors


def test_sixteen_clients_no_errors_no_resource_growth(server):
    # Warm-up: lazily started workers, pools and the recorder's blueprint stream reach their steady size.
    run_load(server.url, scale=0.1)
    # One recording per rollout worker at once, so that each worker process builds its recorder now.
    recordings = [
        threading.Thread(
            target=httpx.post,
            args=(f"{server.url}/rollout",),
            kwargs={"json": {"z": Z.tolist(), "steps": 100, "format": "rrd"}, "timeout": 60},
        )
        for _ in range(server.settings.rollout_workers)
    ]
    for t in recordings:
        t.start()
    for t in recordings:
        t.join()
    time.sleep(0.5)
    threads_before, fds_before = process_resources()
    names_before = thread_names()
    workers = server.app.state.service.rollouts.worker_pids()
    workers_before = {pid: (*process_resources(pid), resident_mib(pid)) for pid in workers}
    memory_before = resident_mib()
    made, answered, errors = run_load(server.url)
    assert not errors, errors[:10]
    assert answered == made, (answered, made)
    deadline = time.monotonic() + 30
    while process_resources() > (threads_before, fds_before) and time.monotonic() < deadline:
        time.sleep(0.1)  # closed connections and finished handlers settle
    threads_after, fds_after = process_resources()
    assert threads_after <= threads_before, (names_before, thread_names())
    assert fds_after <= fds_before, (fds_before, fds_after)
    assert resident_mib() <= memory_before + MEMORY_SLACK_MIB, (memory_before, resident_mib())
    assert server.app.state.service.rollouts.worker_pids() == workers  # none died and was replaced
    for pid, (threads, fds, memory) in workers_before.items():
        threads_now, fds_now = process_resources(pid)
        assert threads_now <= threads and fds_now <= fds, (pid, (threads, fds), (threads_now, fds_now))
        assert resident_mib(pid) <= memory + MEMORY_SLACK_MIB, (pid, memory, resident_mib(pid))


def test_the_start_up_heap_is_frozen_while_serving_and_given_back_at_shutdown(tiny_checkpoint):
    """A full collection of the loaded heap stalls every connection for 100-200 ms (service/heap.py)."""
    gc.unfreeze()  # whatever another app of this test process froze
    with serve_in_thread(default_settings(tiny_checkpoint).model_copy(update={"rollout_workers": 1})) as running:
        assert httpx.get(f"{running.url}/readyz").status_code == 200
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0
