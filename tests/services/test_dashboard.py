"""The dashboard's files as the API serves them (in process): open without a key while the
data stays behind it, not API operations, nothing served but the page's own files.
The page itself is tested in Chromium: test_dashboard_browser.py."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from services.api.routes.dashboard import STATIC_DIR, static_files


@pytest.fixture(scope="module")
def anonymous(unit_env):
    """A client without a key, on a service where keys exist."""
    from services.api.main import app

    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def test_page_and_its_files_need_no_key_but_data_does(anonymous):
    page = anonymous.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "script-src 'self'" in page.headers["content-security-policy"]
    assert page.headers["x-content-type-options"] == "nosniff"
    # Every file the page and its modules refer to is served, with its type, without a key.
    referenced = set(re.findall(r'(?:src|href)="/dashboard/([^"]+)"', page.text))
    for module in STATIC_DIR.glob("*.js"):
        referenced |= set(re.findall(r'from "\./([^"]+)"', module.read_text()))
    assert referenced == set(static_files()) - {"index.html"}
    types = {".js": "text/javascript", ".css": "text/css"}
    for name in referenced:
        response = anonymous.get(f"/dashboard/{name}")
        assert response.status_code == 200, name
        assert response.headers["content-type"].startswith(types[name[name.rindex("."):]]), name
        assert response.content == (STATIC_DIR / name).read_bytes()
    assert anonymous.get("/v1/campaigns").status_code == 401


@pytest.mark.parametrize("path", ["/dashboard/nope.js", "/dashboard/..%2Froutes%2Fdashboard.py",
                                  "/dashboard/%2E%2E%2F%2E%2E%2Fconfig.py", "/dashboard/", "/dashboard/app.js/x"])
def test_only_the_page_files_are_served(anonymous, path):
    response = anonymous.get(path)
    assert response.status_code == 404
    assert response.json()["detail"][0]["field"] == "path"


def test_not_in_the_openapi(anonymous):
    paths = anonymous.get("/v1/openapi.json").json()["paths"]
    assert paths and all(p.startswith("/v1/") for p in paths)


def test_the_files_are_package_data():
    """pyproject ships every dashboard file in the wheel (no build step anywhere)."""
    import tomllib
    from fnmatch import fnmatch

    from services.launcher import ROOT

    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["services.api"]
    for name in static_files():
        assert any(fnmatch(f"dashboard/{name}", g) for g in globs), name
