"""POST /rollout: a MuJoCo rollout on the server, streamed as JSON Lines (or msgpack), or as a .rrd recording."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from typing import Annotated, Any

import numpy as np
import torch
from bfm_client import codec
from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import StreamingResponse
from starlette.types import Receive, Scope, Send

from service import library, tasks
from service.deps import check_width, to_numpy
from service.errors import bad_input
from service.rollouts import FrameChannel, RolloutPlan, TrajectoryRecorder, simulate
from service.schemas import RewardInference, RolloutRequest
from service.state import ServiceState, get_state
from service.wire import WireRoute, wants_msgpack
from sim.bodies import BodyPoses

log = logging.getLogger("service")
router = APIRouter(tags=["rollout"], route_class=WireRoute)
State = Annotated[ServiceState, Depends(get_state)]
DEFAULT_STEPS = 200
JSONL = "application/x-ndjson"
RRD = "application/octet-stream"
DISCONNECT_POLL_S = 0.2  # how often a recording rollout checks that its client is still there


def _init(state: ServiceState, body: RolloutRequest, clip: Any) -> Any:
    init, backend = body.init, state.backend
    if isinstance(init, str):
        library.init(init, backend)  # refused here, before any stream starts
        if init == "default" and clip is not None:
            return (clip.qpos[0], clip.qvel[0])  # tracking starts on the motion's first frame
        return init
    if init.pose is not None:
        return library.pose(init.pose, backend)
    qpos = check_width(init.qpos, backend.nq, "init.qpos").astype(np.float64)
    qvel = (
        np.zeros(backend.nv)
        if init.qvel is None
        else check_width(init.qvel, backend.nv, "init.qvel").astype(np.float64)
    )
    return (qpos, qvel)


def plan_rollout(state: ServiceState, body: RolloutRequest) -> RolloutPlan:
    """Turn the request's task into z (inferring it where needed) and check every limit."""
    model, clip, default_steps = state.model, None, DEFAULT_STEPS
    if body.z is not None:
        z = np.atleast_2d(check_width(body.z, model.z_dim, "z"))
        task = {"z": "given", "rows": len(z)}
        if body.z.ndim == 2 and len(z) > 1:
            default_steps = len(z)
    elif body.reward is not None:
        inferred = tasks.reward_from_spec(
            state, body.reward, RewardInference(weighted=body.weighted, method=body.method)
        )
        z, task = (
            inferred.z[None],
            {"reward": body.reward, "method": inferred.method, "num_samples": inferred.num_samples},
        )
    elif body.goal is not None:
        z = np.atleast_2d(tasks.goal(state, body.goal).z)
        task = {"goal": body.goal.model_dump(exclude_none=True)} if body.goal.pose else {"goal": "given"}
    else:
        obs, clip = tasks.tracking_observations(state, body.tracking)
        z = to_numpy(model.infer_tracking(obs))
        default_steps = len(z)
        task = {"tracking": body.tracking.clip or "given", "frames": len(z)}
    steps = body.steps or default_steps
    if steps > state.settings.max_steps:
        raise bad_input(f"steps: at most {state.settings.max_steps} per rollout, got {steps}")
    if len(z) > 1 and steps > len(z):
        raise bad_input(f"steps: {steps} asked but only {len(z)} per-step z rows")
    spec = body.score if body.score is not None else body.reward
    task |= {
        "steps": steps,
        "seed": body.seed,
        "init": body.init if isinstance(body.init, str) else "given",
        "mean": body.mean,
    }
    if body.score is not None:
        task["score"] = body.score
    return RolloutPlan(
        z=torch.tensor(z, dtype=torch.float32, device=model.device),  # one copy (msgpack arrays are read-only), once
        steps=steps,
        init=_init(state, body, clip),
        seed=body.seed,
        mean=body.mean,
        score=None if spec is None else library.reward(spec, state.backend),
        task=task,
    )


def _finish(state: ServiceState, summary: dict) -> dict:
    state.metrics.steps.inc(summary["steps"])
    state.metrics.rollouts.labels(summary["status"]).inc()
    return summary


def _failed(error: Exception) -> dict:
    log.error("rollout failed", exc_info=error)
    return {
        "type": "summary",
        "steps": 0,
        "return": None,
        "wall_time_s": 0.0,
        "steps_per_s": 0.0,
        "status": "error",
        "detail": "internal error; the server log has the details",
    }


def _streamed(request: Request, state: ServiceState, plan: RolloutPlan, with_bodies: bool) -> StreamingResponse:
    msgpack = wants_msgpack(request)
    encode = codec.packb if msgpack else (lambda item: json.dumps(codec.to_jsonable(item)).encode() + b"\n")
    channel = FrameChannel(asyncio.get_running_loop())
    dt = state.backend.control_dt

    def job(backend: Any) -> None:
        poses = BodyPoses(backend.model) if with_bodies else None  # this rollout's own scratch MjData

        def sink(step: int, qpos: np.ndarray, action: np.ndarray, reward: float | None) -> bool:
            frame = {"type": "frame", "step": step, "time": (step + 1) * dt, "qpos": qpos, "action": action}
            if reward is not None:
                frame["reward"] = reward
            if poses is not None:
                frame["body_pos"], frame["body_quat"] = poses(qpos)
            return channel.put((encode(frame), False))  # encoded here, on the worker, not on the event loop

        try:
            summary = _finish(state, simulate(state.model, backend, plan, sink, channel.cancelled))
        except Exception as error:  # noqa: BLE001 (a bug: still end the stream cleanly)
            summary = _failed(error)
        channel.close((encode(summary), True))

    state.rollouts.submit(job, channel.cancelled)  # before the response starts: a full pool is still a clean 503

    async def body():
        while True:
            items = await channel.get_many()
            yield b"".join(data for data, _ in items)
            if items[-1][1]:
                return

    return _CancellingStream(channel.cancelled, body(), media_type=codec.MSGPACK if msgpack else JSONL)


class _CancellingStream(StreamingResponse):
    """Sets `cancelled` once the response is over, however it ends: streamed to the end, the client gone mid-way,
    or gone before the body generator even started (whose own `finally` would then never run)."""

    def __init__(self, cancelled: threading.Event, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.cancelled = cancelled

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self.cancelled.set()


async def _recorded(request: Request, state: ServiceState, plan: RolloutPlan) -> Response:
    channel_cancelled = threading.Event()
    backend = state.backend

    def job(worker_backend: Any) -> bytes | None:
        frames = TrajectoryRecorder(plan.steps, backend.nq, backend.action_dim, plan.score is not None)
        summary = _finish(state, simulate(state.model, worker_backend, plan, frames, channel_cancelled))
        if summary["status"] == "cancelled":
            return None
        return state.recorder.build(frames.trajectory(plan.task, summary))

    future = asyncio.wrap_future(state.rollouts.submit(job, channel_cancelled))
    try:
        while not future.done():
            await asyncio.wait({future}, timeout=DISCONNECT_POLL_S)
            if not future.done() and await request.is_disconnected():
                channel_cancelled.set()
                return Response(status_code=499)  # nobody reads it; ends the handler promptly
        data = future.result()
    finally:
        channel_cancelled.set()
    headers = {"Content-Disposition": 'attachment; filename="rollout.rrd"'}
    return Response(data or b"", media_type=RRD, headers=headers)


@router.post(
    "/rollout",
    summary="Run a rollout server-side: JSON Lines frames + summary, or a .rrd recording",
    responses={
        200: {
            "description": "frames then a summary line, or the .rrd file",
            "content": {JSONL: {}, codec.MSGPACK: {}, RRD: {}},
        }
    },
    response_class=StreamingResponse,
)
async def rollout(request: Request, body: RolloutRequest, state: State):
    plan = await state.run(plan_rollout, state, body)
    if body.format == "rrd":
        return await _recorded(request, state, plan)
    return _streamed(request, state, plan, body.bodies)
