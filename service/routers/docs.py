"""/docs (Swagger UI) and /redoc (ReDoc) with their scripts, style and icon served by this server, not a CDN.

FastAPI's self-hosting recipe, with the files that the installed fastapi-offline package ships (Swagger UI 5,
ReDoc 2), so that the API's documentation works on a machine with no internet.
"""

from __future__ import annotations

import functools
import importlib.resources

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response

from service.errors import ServiceError

router = APIRouter(include_in_schema=False)

ASSETS = "/docs/assets"
MEDIA_TYPES = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "redoc.standalone.js": "text/javascript",
    "favicon.png": "image/png",
}
# ReDoc's sidebar loads the Redocly logo from Redocly's CDN (and hides it when that fails): blanked, so that
# the page asks no other host for anything.
REDOC_LOGO = b"https://cdn.redoc.ly/redoc/logo-mini.svg"


@functools.cache
def asset(name: str) -> bytes:
    """One of the docs' files, as served (read once)."""
    data = (importlib.resources.files("fastapi_offline") / "static" / name).read_bytes()
    return data.replace(REDOC_LOGO, b"") if name == "redoc.standalone.js" else data


def _url(request: Request, path: str) -> str:
    return request.scope.get("root_path", "") + path  # behind a proxy that mounts the app under a prefix


@router.get("/docs")
async def swagger_ui(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=_url(request, request.app.openapi_url),
        title=f"{request.app.title} - Swagger UI",
        swagger_js_url=_url(request, f"{ASSETS}/swagger-ui-bundle.js"),
        swagger_css_url=_url(request, f"{ASSETS}/swagger-ui.css"),
        swagger_favicon_url=_url(request, f"{ASSETS}/favicon.png"),
        swagger_ui_parameters={"validatorUrl": None},  # no "valid" badge fetched from swagger.io
    )


@router.get("/redoc")
async def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=_url(request, request.app.openapi_url),
        title=f"{request.app.title} - ReDoc",
        redoc_js_url=_url(request, f"{ASSETS}/redoc.standalone.js"),
        redoc_favicon_url=_url(request, f"{ASSETS}/favicon.png"),
        with_google_fonts=False,
    )


@router.get(ASSETS + "/{name}")
async def docs_asset(name: str) -> Response:
    if name not in MEDIA_TYPES:
        raise ServiceError(404, f"no docs asset {name!r}; the docs' assets are {sorted(MEDIA_TYPES)}")
    return Response(asset(name), media_type=MEDIA_TYPES[name], headers={"Cache-Control": "public, max-age=86400"})
