"""/docs and /redoc work without internet: every script, style sheet and icon they load is served by
the service itself (Swagger UI and ReDoc ship with the package), none from another host."""

import re

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token="t", flush_interval_s=0.05))) as c:
        yield c


def _references(html: str) -> list[str]:
    """The URLs a page loads: src= and href= attributes, and url: / *_url: keys of its inline script."""
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)
    refs += re.findall(r"""\burl\s*:\s*["']([^"']+)["']""", html)
    refs += re.findall(r"""["'](https?://[^"']+)["']""", html)
    return refs


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_api_pages_load_nothing_from_another_host(client, page):
    reply = client.get(page)
    assert reply.status_code == 200
    refs = _references(reply.text)
    assert any(r.endswith(".js") for r in refs), f"{page} loads no script: {refs}"
    external = [r for r in refs if re.match(r"^(?:[a-z]+:)?//", r)]
    assert not external, f"{page} loads from other hosts: {external}"
    for ref in refs:
        asset = client.get(ref)
        assert asset.status_code == 200, f"{page}: {ref} → {asset.status_code}"
        assert len(asset.content) > 0, f"{page}: {ref} is empty"


def test_redoc_uses_no_web_fonts(client):
    assert "fonts.googleapis" not in client.get("/redoc").text


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_api_pages_tell_the_browser_to_load_from_the_service_only(client, page):
    """ReDoc's bundle asks cdn.redoc.ly for its logo whatever its options: the page's policy stops it."""
    policy = client.get(page).headers.get("content-security-policy", "")
    assert "default-src 'self'" in policy
    assert "img-src 'self' data:" in policy
    assert "content-security-policy" not in client.get("/api/health").headers
