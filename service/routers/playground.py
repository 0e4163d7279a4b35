"""GET /playground: the browser page, static files shipped in the package (no build step, nothing fetched)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parents[1] / "static" / "playground"
PREFIX = "/playground"

router = APIRouter(tags=["playground"])


@router.get(PREFIX, include_in_schema=False)
async def playground() -> FileResponse:
    return FileResponse(STATIC / "index.html")  # it names its files by absolute path: no trailing slash needed


def mount(app: FastAPI) -> None:
    """Serve the page's files under /playground/ (index.html at the folder itself too)."""
    app.mount(f"{PREFIX}/", StaticFiles(directory=STATIC, html=True), name="playground")
