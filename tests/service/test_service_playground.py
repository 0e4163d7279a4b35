"""The playground's files as the server serves them: every module the page loads is there, nothing is fetched
from elsewhere, the vendored library keeps its licence, and the page needs no API key (its calls do)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import httpx

from service.routers.playground import STATIC

ROOT = Path(__file__).resolve().parents[2]
IMPORT = re.compile(r"""(?:import|from)\s*(?:[\w*{}\s,]+from\s*)?["']([^"']+)["']""")


def _page_files() -> list[Path]:
    return [STATIC / "index.html", STATIC / "style.css", *sorted((STATIC / "js").glob("*.js"))]


def test_playground_serves_the_page_with_or_without_the_slash(client):
    page = client.get("/playground", follow_redirects=False)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert client.get("/playground/", follow_redirects=False).text == page.text
    for element_id in ("run", "status", "viewer", "return"):  # the ids the README documents for tests
        assert f'id="{element_id}"' in page.text


def test_every_module_the_page_loads_is_served(client):
    page = (STATIC / "index.html").read_text()
    wanted = set(re.findall(r'(?:src|href)="(?!data:)([^"]+)"', page))
    wanted |= set(re.findall(r'"three":\s*"([^"]+)"', page))  # the import map
    for module in (STATIC / "js").glob("*.js"):
        for target in IMPORT.findall(module.read_text()):
            assert target == "three" or target.startswith("."), (module.name, target)
            if target != "three":
                wanted.add(str((module.parent / target).resolve().relative_to(STATIC)))
    assert "vendor/three/OrbitControls.js" in wanted and "/playground/vendor/three/three.module.js" in wanted
    for path in wanted:
        answer = client.get(path if path.startswith("/") else f"/playground/{path}")
        assert answer.status_code == 200, path
        if path.endswith(".js"):
            assert "javascript" in answer.headers["content-type"], path  # ES modules need a JS type


def test_nothing_is_fetched_from_another_host():
    for file in _page_files():
        assert not re.search(r"""https?://|["'(]//\w""", file.read_text()), file.name
    three = (STATIC / "vendor" / "three" / "three.module.js").read_text()
    assert re.findall(r"from\s*'([^']+)'", three) == ["./three.core.js"] * len(re.findall(r"from\s*'", three))


def test_the_vendored_library_keeps_its_licence_and_ships_in_the_package():
    licence = (STATIC / "vendor" / "three" / "LICENSE").read_text()
    assert "MIT License" in licence and "three.js authors" in licence
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "static/**/*" in package_data["service"]
    assert STATIC.is_relative_to(ROOT / "service")


def test_the_page_needs_no_key_but_its_calls_do(strict_server):
    with httpx.Client(base_url=strict_server.url, timeout=30) as anonymous:
        assert anonymous.get("/playground/").status_code == 200
        assert anonymous.get("/playground/js/api.js").status_code == 200
        assert anonymous.get("/model/bodies").status_code == 401
        assert anonymous.get("/playgroundx").status_code == 401  # only the page's own folder is open
