"""Python's cyclic collector and a server's long-lived heap: full collections kept off the request path.

Loaded, a server holds about 235,000 objects the collector tracks (torch modules, the checkpoint's buffer and
caches, pydantic's schemas, dm_control); a full collection walks all of them, ~200 ms on a loaded 2-core machine,
a stall for every connection, which requests' allocations triggered every few seconds under load (64 /act
connections: p99 211-301 ms, 33-42 ms frozen). `gc.freeze()` puts what start-up loaded out of the collector's
reach; what requests allocate is collected as before.
"""

from __future__ import annotations

import gc


def freeze_startup_heap() -> None:
    """Collect once, then exempt every object alive now from later collections (call when loaded)."""
    gc.collect()
    gc.freeze()


def release_startup_heap() -> None:
    """Give the frozen objects back to the collector (on shutdown: an app may be one of several in a process)."""
    gc.unfreeze()
