"""Access and paths: the token policy of `pbsc demo` (app.live.demo.access), the token on REST, the
WebSocket and the feedback page of a real server started with `--token` on 127.0.0.1, and
path-traversal attempts, which get a 4xx and no file content.

No test binds another address than loopback: the decision for 0.0.0.0 and others is tested on
the function that makes it and prints it.
"""

from __future__ import annotations

import asyncio
import http.client
import json
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
import websockets
from conftest import running_demo

from app.live.demo import access, is_loopback
from app.tools.harness import DemoOptions

TOKEN = "s3cret-t0ken_for.tests"
ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "app" / "live" / "rest" / "web_assets"


# The policy ---------------------------------------------------------------------------------


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_needs_no_token_unless_given(host):
    assert is_loopback(host)
    assert access(host, None) == (None, [])
    token, lines = access(host, TOKEN)
    assert token == TOKEN
    assert lines == [
        "access token: the one given with --token  "
        "(send `Authorization: Bearer TOKEN` or add ?token=TOKEN)"
    ]


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "10.0.0.1", "pbsc.example"])
def test_any_other_address_warns_and_requires_a_token(host):
    assert not is_loopback(host)
    token, lines = access(host, None)
    assert len(token) >= 32 and token.replace("-", "").replace("_", "").isalnum()
    warning, shown = lines
    assert warning.startswith(f"WARNING: bound to {host}, so reachable from other machines.")
    assert "require the access token" in warning and "Viser" in warning
    assert shown.startswith(f"access token: {token}  ")
    assert access(host, None)[0] != token, "a fresh token every start"

    given, lines = access(host, TOKEN)
    assert given == TOKEN and lines[0] == warning
    assert TOKEN not in lines[1], "a token given on the command line is not echoed"


def test_empty_token_is_refused(tmp_path, capsys):
    from app.cli import main

    assert main(["demo", "--no-viewer", "--token", " ", "--data", str(tmp_path)]) == 2
    assert "--token is empty" in capsys.readouterr().err


# A server that requires the token ---------------------------------------------------------


@pytest.fixture(scope="module")
def demo_url(tmp_path_factory):
    """Base URL of a demo server on 127.0.0.1 started with --token TOKEN; what it printed must
    name the token's origin and not the token."""
    with running_demo(tmp_path_factory.mktemp("data"), DemoOptions(token=TOKEN)) as demo:
        yield demo.base
    assert "access token: the one given with --token" in demo.output
    assert TOKEN not in demo.output


def bearer(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def session_id(demo_url):
    with httpx.Client(base_url=demo_url, timeout=10, headers=bearer()) as http:
        sid = http.post("/api/sessions", json={}).json()["id"]
        yield sid
        http.delete(f"/api/sessions/{sid}")


REFUSED = [
    ({}, {}),
    (bearer("wrong"), {}),
    (bearer(TOKEN + "x"), {}),
    (bearer(TOKEN[:-1]), {}),
    ({"Authorization": f"Basic {TOKEN}"}, {}),
    ({"Authorization": TOKEN}, {}),
    ({}, {"token": "wrong"}),
    ({}, {"token": ""}),
    ({}, {"token": "tökén-ünïcode"}),
    ({}, {"access_token": TOKEN}),
]


@pytest.mark.parametrize(("headers", "params"), REFUSED)
@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/api/sessions"),
        ("POST", "/api/sessions"),
        ("GET", "/api/sessions/{sid}/state"),
        ("POST", "/api/sessions/{sid}/reset"),
        ("DELETE", "/api/sessions/{sid}"),
        ("GET", "/api/trials"),
        ("GET", "/api/params"),
        ("GET", "/feedback"),
        ("GET", "/no/such/page"),
    ],
)
def test_without_the_token_401(demo_url, session_id, method, path, headers, params):
    url = demo_url + path.replace("{sid}", session_id)
    response = httpx.request(method, url, headers=headers, params=params, timeout=10)
    assert response.status_code == 401, response.text
    assert response.json()["detail"].startswith("token: missing or wrong")
    assert response.headers["www-authenticate"] == "Bearer"


def test_with_the_token_200(demo_url, session_id):
    with httpx.Client(base_url=demo_url, timeout=10) as http:
        for auth in ({"headers": bearer()}, {"params": {"token": TOKEN}}):
            sessions = http.get("/api/sessions", **auth)
            assert sessions.status_code == 200 and session_id in sessions.text
            state = http.get(f"/api/sessions/{session_id}/state", **auth)
            assert state.status_code == 200 and state.json()["id"] == session_id
        lowercase = http.get("/api/sessions", headers={"Authorization": f"bearer {TOKEN}"})
        assert lowercase.status_code == 200
        page = http.get("/feedback", params={"session": session_id, "token": TOKEN})
        assert page.status_code == 200 and "<canvas" in page.text
        # The page's own files and the API docs hold no data and stay open (the page cannot
        # pass its token on to its <script> and <link> requests).
        for path in ("/assets/feedback.js", "/assets/feedback.css", "/docs", "/openapi.json"):
            assert http.get(path).status_code == 200, path
        spec = http.get("/openapi.json").json()
        assert "401" in spec["paths"]["/api/sessions"]["get"]["responses"]


def ws_url(base: str, path: str) -> str:
    return base.replace("http", "ws", 1) + path


@pytest.mark.parametrize(
    ("query", "headers"),
    [("", {}), ("?token=wrong", {}), ("", bearer("wrong")), (f"?token={TOKEN}x", {})],
)
def test_websocket_without_the_token_is_refused(demo_url, session_id, query, headers):
    async def connect():
        url = ws_url(demo_url, f"/ws/sessions/{session_id}{query}")
        with pytest.raises(websockets.InvalidStatus) as refused:
            async with websockets.connect(url, additional_headers=headers):
                pass
        return refused.value.response

    response = asyncio.run(connect())
    assert response.status_code == 401
    assert json.loads(response.body)["detail"].startswith("token: missing or wrong")


@pytest.mark.parametrize(("query", "headers"), [(f"?token={TOKEN}", {}), ("", bearer())])
def test_websocket_with_the_token_streams(demo_url, session_id, query, headers):
    async def hello():
        url = ws_url(demo_url, f"/ws/sessions/{session_id}{query}")
        async with websockets.connect(url, additional_headers=headers) as ws:
            return json.loads(await ws.recv()), json.loads(await ws.recv())

    hello, state = asyncio.run(hello())
    assert hello["type"] == "hello" and hello["session"] == session_id
    assert state["type"] == "state"


# Paths -------------------------------------------------------------------------------------


def raw_get(base: str, target: str, token: bool = True) -> tuple[int, str]:
    """GET `target` exactly as written (no client-side normalisation of `..` or `%2f`), with
    the token unless not `token`; (status, body)."""
    url = urlsplit(base)
    connection = http.client.HTTPConnection(url.hostname, url.port, timeout=10)
    try:
        connection.request("GET", target, headers=bearer() if token else {})
        response = connection.getresponse()
        return response.status, response.read().decode(errors="replace")
    finally:
        connection.close()


TRAVERSALS = [
    "/assets/../pyproject.toml",
    "/assets/../../../../etc/passwd",
    "/assets/..%2fpyproject.toml",
    "/assets/..%2F..%2F..%2F..%2Fetc%2Fpasswd",
    "/assets/%2e%2e/pyproject.toml",
    "/assets/%2e%2e%2fpyproject.toml",
    "/assets/%252e%252e%252fpyproject.toml",
    "/assets/..%5cpyproject.toml",
    "/assets/....//pyproject.toml",
    "/assets//etc/passwd",
    "/assets/%2fetc%2fpasswd",
    "/assets/feedback.js%00.html",
    "/assets/",
    "/assets/../app/api.py",
    "/assets/../../work/main/pyproject.toml",
    "/../pyproject.toml",
    "/feedback/../pyproject.toml",
    "/api/trials/..%2f..%2fpyproject.toml",
    "/api/trials/1%2f..%2f..%2fpyproject.toml/samples.csv",
    "/api/sessions/..%2f..%2fetc%2fpasswd/state",
    "/api/sessions/../../etc/passwd/state",
]


@pytest.mark.parametrize("target", TRAVERSALS)
def test_path_traversal_gets_4xx_and_no_file(demo_url, target):
    status, body = raw_get(demo_url, target)
    assert 400 <= status < 500, (status, body[:200])
    assert "[project]" not in body and "root:" not in body and "def create_app" not in body
    if status != 404:
        assert json.loads(body)["detail"]


@pytest.mark.parametrize(
    "target", ["/assets/../api/sessions", "/assets/%2e%2e/api/sessions", "/docs/../api/sessions"]
)
def test_open_paths_do_not_reach_the_api(demo_url, session_id, target):
    """The paths served without the token are matched as written: `..` does not leave them."""
    status, body = raw_get(demo_url, target, token=False)
    assert status in (401, 404) and session_id not in body


@pytest.mark.parametrize("session", ["../../etc/passwd", "..%2f..%2fpyproject.toml", "/etc"])
def test_feedback_session_is_not_a_path(demo_url, session):
    """The page is one fixed file; its `session` is read by its script, never by the server."""
    status, body = raw_get(demo_url, f"/feedback?token={TOKEN}&session={session}")
    assert status == 200
    assert body == (ASSETS / "feedback.html").read_text()


def test_the_assets_are_served(demo_url):
    status, body = raw_get(demo_url, "/assets/feedback.js")
    assert status == 200 and body == (ASSETS / "feedback.js").read_text()


@pytest.mark.browser
@pytest.mark.slow
def test_feedback_page_passes_its_token_to_the_websocket(demo_url, session_id):
    """In Chromium: the page opened with ?token= streams; the same page without it is a 401."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path="/usr/bin/chromium", args=["--no-sandbox", "--disable-gpu"]
        )
        try:
            page = browser.new_page()
            page.goto(f"{demo_url}/feedback?session={session_id}&token={TOKEN}")
            page.wait_for_function("Number(document.getElementById('updates').textContent) > 5")
            assert page.text_content("#status") == "live"
            assert page.goto(f"{demo_url}/feedback?session={session_id}").status == 401
        finally:
            browser.close()
