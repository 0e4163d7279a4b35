"""Zero-shot task inference: a reward, a goal or a motion becomes z."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request

from service import tasks
from service.schemas import GoalRequest, InferRewardRequest, TrackingRequest, ZResponse
from service.state import ServiceState, get_state
from service.wire import WireRoute, respond

router = APIRouter(prefix="/infer", tags=["infer"], route_class=WireRoute)
State = Annotated[ServiceState, Depends(get_state)]


def _answer(request: Request, inferred: tasks.InferredZ, **extra) -> object:
    body = {"z": inferred.z, "method": inferred.method, **extra}
    if inferred.num_samples is not None:
        body |= {"num_samples": inferred.num_samples, "source": inferred.source}
    return respond(request, body)


@router.post("/reward", response_model=ZResponse, summary="z for a reward: your samples, or a named/composed reward")
async def infer_reward(request: Request, body: InferRewardRequest, state: State):
    if body.samples is not None:
        inferred = await state.bulk.run(tasks.reward_from_samples, body.samples, body)
    else:
        task = tasks.buffer_task(state, body.reward, body)
        # A hit is answered here, on the event loop: no hop to bulk inference, no wait behind its queue.
        inferred = tasks.cached_reward(state, task) or await tasks.reward_on_buffer(state, task)
    return _answer(request, inferred)


@router.post("/goal", response_model=ZResponse, summary="z for a goal: a pose name, qpos or an observation")
async def infer_goal(request: Request, body: GoalRequest, state: State):
    return _answer(request, await state.bulk.run(tasks.goal, body))


@router.post("/tracking", response_model=ZResponse, summary="one z per control step to track a motion")
async def infer_tracking(request: Request, body: TrackingRequest, state: State):
    inferred = await state.bulk.run(tasks.tracking, body)
    return _answer(request, inferred, steps=len(inferred.z), control_dt=state.backend.control_dt)
