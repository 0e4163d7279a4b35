"""HumEnv reward relabelling and start-up, measured: needs HumEnv (`make humenv`); not part of `python -m bench`.

    python -m bench.humenv_bench [--states 500000] [--relabel-states 40000] [--out DIR]

- relabelling throughput: HumEnv's reward function per state, in this process and on every core;
- start-up (`service.state.load_checkpoint`) with a generated Meta Motivo-style HDF5 buffer of `--states` rows and
  a random-weight checkpoint of metamotivo-S-1's sizes (z 256, B 256 x 2, F and actor 1024 x 2);
- the first relabelling of a task on that buffer (scores every row) against the second (cached scores: one
  weighted sum; the service's z cache would answer a repeated request without even that).
States are HumEnv's own (random actions from its resets), repeated to the sizes asked.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

import model
import sim
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig
from sim import humenv_rewards

S1_LIKE = ModelConfig(
    obs_dim=358,
    action_dim=69,
    archi=ArchiConfig(
        z_dim=256,
        f=ForwardConfig(hidden_dim=1024, hidden_layers=2),
        b=BackwardConfig(hidden_dim=256, hidden_layers=2),
        actor=ActorConfig(hidden_dim=1024, hidden_layers=2),
    ),
)


def humenv_rows(env: sim.Backend, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n visited states (next qpos, qvel, observation and the action that led there), float32."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {"qpos": [], "qvel": [], "observation": [], "action": []}
    for i in range(n):
        if i % 50 == 0:
            env.reset(seed=seed + i, init="default_and_fall")
        action = rng.uniform(-1, 1, env.action_dim)
        try:
            obs = env.step(action)
        except sim.SimulationError:
            obs = env.reset(seed=seed + i + 1)
        qpos, qvel = env.get_state()
        for key, value in zip(rows, (qpos, qvel, obs, action), strict=True):
            rows[key].append(value)
    return {k: np.asarray(v, np.float32) for k, v in rows.items()}


def repeated(rows: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    return {k: np.resize(v, (n, v.shape[1])) for k, v in rows.items()}


def relabel_rate(library: humenv_rewards.HumEnvRewards, rows: dict[str, np.ndarray], task: str) -> float:
    states = library.states(rows["qpos"], rows["qvel"], rows["action"])
    started = time.perf_counter()
    library.parse({"name": task})(states)
    return len(states) / (time.perf_counter() - started)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.humenv_bench", description=__doc__.split("\n")[0])
    parser.add_argument("--states", type=int, default=500_000, help="rows of the generated start-up buffer")
    parser.add_argument("--relabel-states", type=int, default=40_000, help="rows per throughput measurement")
    parser.add_argument("--out", type=Path, default=None, help="write humenv_bench.json here")
    args = parser.parse_args(argv)
    env = sim.make_backend({"id": "humenv"})
    base = humenv_rows(env, 2_000)
    results: dict = {"cpus": os.cpu_count()}

    one = humenv_rewards.HumEnvRewards(env.model, {}, processes=1)
    results["relabel_states_per_s_1_process"] = relabel_rate(one, repeated(base, args.relabel_states // 4), "jump-2")
    every = humenv_rewards.HumEnvRewards(env.model, {}, processes=os.cpu_count())
    big = repeated(base, args.relabel_states)
    states = every.states(big["qpos"], big["qvel"], big["action"])
    started = time.perf_counter()
    every.parse({"name": "jump-2"})(states[np.arange(humenv_rewards.PARALLEL_MIN_ROWS)])  # spawns the workers
    results["worker_start_and_first_chunk_s"] = time.perf_counter() - started
    started = time.perf_counter()
    every.parse({"name": "move-ego-0-2"})(states)
    results["relabel_states_per_s_all_cores"] = args.relabel_states / (time.perf_counter() - started)
    del states, every

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "s1-like"
        model.save(model.BFM(S1_LIKE, model.FBNetworks(S1_LIKE)), folder)
        (folder / model.checkpoint.METADATA_FILE).unlink()
        buffer_file = Path(tmp) / f"buffer_inference_{args.states}.hdf5"
        with h5py.File(buffer_file, "w") as handle:
            for key, value in repeated(base, args.states).items():
                handle[key if key == "action" else f"next_{key}"] = value
        from service.settings import Settings
        from service.state import load_checkpoint

        started = time.perf_counter()
        checkpoint = load_checkpoint(Settings(checkpoint=folder, inference_buffer=buffer_file))
        results["startup_s"] = time.perf_counter() - started
        results["startup_buffer_states"] = len(checkpoint.buffer)
        task = checkpoint.backend.rewards.parse({"name": "move-ego-0-2"})

        def request() -> float:
            started = time.perf_counter()
            checkpoint.buffer.infer(task, "plain")
            return time.perf_counter() - started

        results["first_request_s"] = request()  # relabels every row
        results["second_request_s"] = min(request() for _ in range(5))  # the cached scores: one weighted sum
    results["second_vs_first"] = results["second_request_s"] / results["first_request_s"]
    results["model"] = dataclasses.asdict(S1_LIKE)["archi"]
    text = json.dumps(results, indent=2)
    print(text)
    if args.out is not None:
        (args.out / "humenv_bench.json").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
