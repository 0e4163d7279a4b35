"""Bulk inference: the routers' heavy, stateless calls (z from rewards, goals and motions, /value), run by one
interface with two implementations: the replica's own bulk lane (`LaneInference`, uvicorn and Ray's default)
or a pool of Ray actors (service/engines/ray_bulk.py). Both run the same functions of service/tasks.py on the
same resources (the checkpoint's model, backend and buffer, and the settings); the z cache stays in front.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import model as bfm
import sim
from relabel import RelabelBuffer
from service.errors import bad_input
from service.settings import Settings

T = TypeVar("T")
LANE = "bulk-lane"  # the worker label of the replica's own lane in bfm_bulk_calls_total


class Resources(Protocol):
    """What a bulk call computes with: `ServiceState` in a replica, `Loaded` in an actor."""

    settings: Settings
    model: bfm.BFM
    backend: sim.Backend
    buffer: RelabelBuffer | None


@dataclass(frozen=True)
class Loaded:
    """Resources loaded on their own (a bulk actor: the same checkpoint as its replica)."""

    settings: Settings
    model: bfm.BFM
    backend: sim.Backend
    buffer: RelabelBuffer | None


class BulkInference(Protocol):
    """Runs `fn(resources, *args)` somewhere with the served checkpoint; a ValueError it raises is a 422, a
    ServiceError answers as it is (the same status wherever it ran)."""

    async def start(self) -> None:
        """Load whatever it needs (the lifespan waits)."""

    async def run(self, fn: Callable[..., T], *args: Any) -> T: ...

    async def close(self) -> None: ...


class LaneInference:
    """Bulk calls on the replica's one bulk-lane thread, with the replica's own resources."""

    def __init__(self, resources: Resources, lane: Executor, on_call: Callable[[str], None]) -> None:
        self._resources = resources
        self._lane = lane
        self._on_call = on_call

    async def start(self) -> None:
        """Nothing to load: the replica has loaded the checkpoint."""

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        self._on_call(LANE)
        try:
            return await asyncio.get_running_loop().run_in_executor(self._lane, fn, self._resources, *args)
        except ValueError as error:
            raise bad_input(str(error)) from None

    async def close(self) -> None:
        """The lane is the replica's: it shuts it down."""
