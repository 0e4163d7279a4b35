"""What this server serves: dimensions, backend, checkpoint identity, and the names on offer."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request

import sim
from service import library
from service.schemas import ModelInfo
from service.state import ServiceState, get_state
from service.wire import WireRoute, respond

router = APIRouter(tags=["model"], route_class=WireRoute)


def model_info(state: ServiceState) -> dict:
    model, settings = state.model, state.settings
    names = library.offered(state.backend)
    return {
        "obs_dim": model.obs_dim,
        "action_dim": model.action_dim,
        "z_dim": model.z_dim,
        "seq_length": model.seq_length,
        "backend": state.backend.spec(),
        "control_dt": state.backend.control_dt,
        "checkpoint": {
            "name": state.checkpoint_name,
            "path": str(settings.checkpoint),
            "sha256": state.checkpoint_sha256,
        },
        "inference_buffer_size": 0 if state.buffer is None else len(state.buffer),
        "rewards": names["rewards"],
        "reward_details": sim.describe_rewards(),
        "poses": names["poses"],
        "clips": names["clips"],
        "limits": {
            "max_batch": settings.max_batch,
            "max_steps": settings.max_steps,
            "max_samples": settings.max_samples,
            "max_clip_frames": settings.max_clip_frames,
            "max_body_bytes": settings.max_body_bytes,
            "rollout_workers": settings.rollout_workers,
        },
    }


@router.get("/model", response_model=ModelInfo, summary="Dimensions, backend, checkpoint and names on offer")
async def get_model(request: Request, state: Annotated[ServiceState, Depends(get_state)]):
    return respond(request, model_info(state))
