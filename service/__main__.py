"""`python -m service` (or `bfm-serve`): serve a checkpoint on 127.0.0.1:8000; flags override BFM_* variables."""

from __future__ import annotations

import argparse
import logging
import os
import sys

import uvicorn
from pydantic import ValidationError

from service.settings import Settings
from service.state import StartupError, load_state


def parse_args(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m service", description=__doc__)
    parser.add_argument("--checkpoint", help="checkpoint folder (BFM_CHECKPOINT, default checkpoints/default)")
    parser.add_argument("--host", help="bind address (BFM_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (BFM_PORT, default 8000)")
    parser.add_argument("--workers", type=int, help="worker processes (BFM_WORKERS, default 1)")
    parser.add_argument("--device", help="torch device (BFM_DEVICE, default cpu)")
    parser.add_argument("--torch-threads", type=int, help="torch threads while serving (BFM_TORCH_THREADS, default 1)")
    parser.add_argument("--rollout-workers", type=int, help="concurrent rollouts (BFM_ROLLOUT_WORKERS)")
    parser.add_argument("--max-steps", type=int, help="most steps per rollout (BFM_MAX_STEPS)")
    parser.add_argument("--max-batch", type=int, help="most rows per /act or /value (BFM_MAX_BATCH)")
    parser.add_argument("--act-batch-window-ms", type=float, help="/act batching window (BFM_ACT_BATCH_WINDOW_MS)")
    parser.add_argument("--act-max-batch-rows", type=int, help="rows that close a batch (BFM_ACT_MAX_BATCH_ROWS)")
    parser.add_argument("--max-body-bytes", type=int, help="request body cap (BFM_MAX_BODY_BYTES)")
    parser.add_argument("--api-key", help="require X-API-Key (BFM_API_KEY; prefer the variable: flags show in ps)")
    parser.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    args = vars(parser.parse_args(argv))
    return {k: v for k, v in args.items() if v is not None}


def main(argv: list[str] | None = None) -> int:
    options = parse_args(argv)
    log_level = options.pop("log_level")
    try:
        settings = Settings(**options)
    except ValidationError as error:
        print(f"bfm-serve: bad setting: {error.errors()[0]['loc'][0]}: {error.errors()[0]['msg']}", file=sys.stderr)
        return 2
    logging.basicConfig(level=log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    # Load before uvicorn starts: a bad checkpoint is one line on stderr, not a lifespan traceback.
    try:
        state = load_state(settings)
    except StartupError as error:
        print(f"bfm-serve: {error}", file=sys.stderr)
        return 1
    common = {
        "host": settings.host,
        "port": settings.port,
        "log_level": log_level,
        "ws_max_size": settings.max_body_bytes,
        # Without a bound, a client that stops reading a rollout stream would hold shutdown forever.
        "timeout_graceful_shutdown": settings.graceful_shutdown_s,
    }
    if settings.workers > 1:
        # Worker processes build their own app (and model) from the environment: hand them the flags there.
        state.close()
        for key, value in options.items():
            os.environ[f"BFM_{key.upper()}"] = str(value)
        uvicorn.run("service.main:create_app", factory=True, workers=settings.workers, **common)
    else:
        from service.main import create_app

        uvicorn.run(create_app(settings, preloaded=state), **common)
    return 0


if __name__ == "__main__":
    sys.exit(main())
