"""Only the operator drives the studio: every page and websocket needs the studio's token, a websocket
must come from the studio's own page (its Origin), and the Host must be the studio's own address (DNS
rebinding). Checked against a real studio with a real websockets client and a real Chromium."""

from __future__ import annotations

import contextlib
import http.server
import math
import socket
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import viser
import websockets.sync.client
from studio_page import StudioPage, running_studio, wait_for
from websockets.exceptions import InvalidStatus

from tng_studio.errors import UsageError
from tng_studio.studio import Studio, StudioConfig
from tng_studio.studio.access import AccessPolicy

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with running_studio(tmp_path_factory.mktemp("access") / "p") as s:
        yield s


def http_get(url: str, headers: dict[str, str] | None = None) -> tuple[int, str, list[str]]:
    """(status, body start, Set-Cookie headers) of a GET."""
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, r.read(200).decode(errors="replace"), r.headers.get_all("Set-Cookie") or []
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode(errors="replace"), []


def ws_open(
    studio: Studio, query: str = "", headers: dict[str, str] | None = None, origin: str | None = None, host: str = "127.0.0.1"
) -> int | str:
    """Open the studio's websocket as a script would (addressed to ``host``, which the Host header
    names); the first message's size, or the refusal status and reason."""

    url = f"ws://{host}:{studio.port}/{query}"
    try:
        with websockets.sync.client.connect(
            url,
            sock=socket.create_connection(("127.0.0.1", studio.port)),
            subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            additional_headers=headers or {},
            origin=origin,  # type: ignore[arg-type]
            open_timeout=10,
        ) as ws:
            return len(ws.recv(timeout=10))
    except InvalidStatus as e:
        return f"HTTP {e.response.status_code}: {e.response.body.decode()}"


def own_origin(studio: Studio) -> str:
    return f"http://127.0.0.1:{studio.port}"


def test_the_page_needs_the_token(studio: Studio) -> None:
    base = f"http://127.0.0.1:{studio.port}/"
    status, body, _ = http_get(base)
    assert status == 403 and "needs its token" in body and "?token=" in body
    status, body, _ = http_get(base + "?token=not-the-token-at-all")
    assert status == 403 and "token is wrong" in body
    status, body, cookies = http_get(studio.url)
    assert status == 200 and "<html" in body
    assert len(cookies) == 1 and "HttpOnly" in cookies[0] and "SameSite=Strict" in cookies[0]


def test_the_websocket_needs_the_token(studio: Studio) -> None:
    assert "HTTP 403" in str(ws_open(studio, origin=own_origin(studio)))
    assert "token is wrong" in str(ws_open(studio, "?token=not-the-token-at-all", origin=own_origin(studio)))
    cookie = {"Cookie": f"tng-studio-token-{studio.port}=not-the-token-at-all"}
    assert "token is wrong" in str(ws_open(studio, headers=cookie, origin=own_origin(studio)))
    # The studio's own page authorises its websocket with the cookie the page set; a script without
    # an Origin (not a browser) may use the token in the query or an Authorization header.
    good = {"Cookie": f"tng-studio-token-{studio.port}={studio.access.token}"}
    assert isinstance(ws_open(studio, headers=good, origin=own_origin(studio)), int)
    assert isinstance(ws_open(studio, f"?token={studio.access.token}"), int)
    assert isinstance(ws_open(studio, headers={"Authorization": f"token {studio.access.token}"}), int)


def test_a_foreign_origin_is_refused_even_with_the_token(studio: Studio) -> None:
    refused = ws_open(studio, f"?token={studio.access.token}", origin="http://evil.example")
    assert isinstance(refused, str) and refused.startswith("HTTP 403") and "Origin 'http://evil.example'" in refused
    other_port = ws_open(studio, f"?token={studio.access.token}", origin="http://127.0.0.1:9999")
    assert isinstance(other_port, str) and "HTTP 403" in other_port


def test_a_foreign_host_is_refused_dns_rebinding(studio: Studio) -> None:
    status, body, _ = http_get(studio.url, {"Host": f"rebind.evil.example:{studio.port}"})
    assert status == 403 and "rebind.evil.example" in body and "--allow-host" in body
    refused = ws_open(studio, f"?token={studio.access.token}", origin="http://rebind.evil.example", host="rebind.evil.example")
    assert isinstance(refused, str) and "HTTP 403" in refused and "DNS rebinding" in refused
    assert http_get(studio.url.replace("127.0.0.1", "localhost"))[0] == 200


def test_host_names_follow_the_bound_address() -> None:
    loopback = AccessPolicy("t" * 20, "127.0.0.1")
    assert loopback.host_allowed("localhost:8080") and loopback.host_allowed("[::1]:8080")
    assert not loopback.host_allowed("192.168.1.7:8080") and not loopback.host_allowed("rebind.evil.example")
    anywhere = AccessPolicy("t" * 20, "0.0.0.0", allow_hosts=("robot.lab",))
    # an IP address cannot be re-pointed by DNS; a name must be this machine's or allowed by --allow-host
    assert anywhere.host_allowed("192.168.1.7:8080") and anywhere.host_allowed("robot.lab:8080")
    assert not anywhere.host_allowed("rebind.evil.example:8080")


def test_a_short_token_is_refused_naming_the_fix(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"--token: .*at least 16 characters.*leave it out for a random one"):
        Studio.start(StudioConfig(root=tmp_path / "p", port=0, token="abc"))


@contextlib.contextmanager
def foreign_site(html: str) -> Iterator[str]:
    """A web page served on another loopback port: another origin, as any site the operator visits."""

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = html.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


def test_a_page_of_another_origin_cannot_use_the_studio(chromium, studio: Studio) -> None:  # type: ignore[no-untyped-def]
    # The operator has the studio open in this browser (so it holds the studio's cookie, which every
    # port of 127.0.0.1 shares), then visits another site, whose script opens the studio's websocket.
    own = StudioPage.open(chromium, studio)
    try:
        before = set(studio.server.get_clients())
        script = f"""<script>
            window.seen = [];
            const ws = new WebSocket("ws://127.0.0.1:{studio.port}/", ["{SUBPROTOCOL}"]);
            ws.onopen = () => window.seen.push("open");
            ws.onmessage = () => window.seen.push("message");
            ws.onerror = () => window.seen.push("error");
            ws.onclose = () => window.seen.push("close");
        </script>"""
        with foreign_site(script) as url:
            page = own.page.context.new_page()
            page.goto(url)
            page.wait_for_function("window.seen.includes('close')", timeout=10_000)
            seen = page.evaluate("window.seen")
            page.close()
        assert "error" in seen and "open" not in seen and "message" not in seen, seen
        assert set(studio.server.get_clients()) - before == set(), "the foreign page became a studio client"
    finally:
        own.close()


def test_the_studios_own_page_works_and_reloads(chromium, studio: Studio) -> None:  # type: ignore[no-untyped-def]
    ui = StudioPage.open(chromium, studio)
    try:
        assert "?token=" in ui.page.url
        ui.page.reload()
        ui.button("Forward i").wait_for(timeout=30_000)
        wait_for(lambda: len(studio.server.get_clients()) >= 1, 10, "the reloaded page to connect")
        start = studio.loop.state.pose.xy
        ui.hold("Forward i", 1.5)
        wait_for(lambda: math.dist(start, studio.loop.state.pose.xy) > 0.1, 10, "the robot to drive forward")
    finally:
        ui.close()
