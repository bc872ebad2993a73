"""Who may use the studio: every HTTP request and websocket upgrade is checked before viser sees it.

The access model follows Jupyter Server's:

- **Token.** A random token (``secrets.token_urlsafe``) is made at start and printed in the studio's
  address (``http://127.0.0.1:8080/?token=...``); ``--token`` or ``$TNG_STUDIO_TOKEN`` fixes it. Every
  request must carry it: in the ``token`` query parameter, in the cookie the studio sets on the first
  page it serves with a valid query token (HttpOnly, SameSite=Strict, named after the port because
  cookies are shared by every port of a host), or in an ``Authorization: token <token>`` header.
  viser's page opens its websocket on the page's address without the query, so the browser's
  websocket is authorised by that cookie; reloads keep working (the address keeps ``?token=``).
- **Origin.** A websocket upgrade that names an Origin must come from the studio's own page: the
  Origin must be ``http://`` or ``https://`` followed by the request's own Host. A browser always sends
  an Origin, so another site's page is refused even though same-site pages share the cookie. A
  client without an Origin is not a browser (a script); it is let in with the token only.
- **Host.** The Host header must name this studio (DNS rebinding defence: a page of a name the
  attacker controls, re-pointed at 127.0.0.1, sends that name): ``localhost``, ``127.0.0.1``, ``::1``
  or the bound address; on a non-loopback bind also any IP address (an IP cannot be re-pointed) and
  the machine's host names; ``--allow-host NAME`` adds a name.

A refusal is an HTTP 403 with a short plain-text reason, logged once per reason and client.

viser 1.1.1 has no hook for this: ``viser.infra.WebsockServer`` passes its own ``process_request``
(the page server) to ``websockets.asyncio.server.serve`` inside a closure. A proxy in front would
leave viser's own port open on loopback, where any local page could still reach it, so the check
must run inside viser's server: :func:`start_viser` wraps ``serve`` only while ``ViserServer()``
starts (viser calls it during construction, in its server thread, before the constructor returns),
composes :class:`Gate` in front of viser's ``process_request``, restores ``serve``, and refuses to
return a server the wrap did not reach.
"""

from __future__ import annotations

import contextlib
import http
import http.cookies
import ipaddress
import logging
import re
import secrets
import socket
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from tng_studio.errors import UsageError

log = logging.getLogger(__name__)

TOKEN_ENV = "TNG_STUDIO_TOKEN"
TOKEN_PARAM = "token"
MIN_TOKEN_CHARS = 16  # a guessable token is no defence; token_urlsafe(32) gives 43
_TOKEN_CHARS = re.compile(r"[A-Za-z0-9_\-.~]+")  # characters that need no escaping in a URL
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")

ProcessRequest = Callable[[ServerConnection, Request], Any]


def new_token() -> str:
    return secrets.token_urlsafe(32)


def checked_token(token: str, source: str = "--token") -> str:
    """``token`` if it is long and URL-safe; else a UsageError naming ``source`` and the fix."""
    if len(token) < MIN_TOKEN_CHARS or not _TOKEN_CHARS.fullmatch(token):
        raise UsageError(
            f"{source}: a studio token must be at least {MIN_TOKEN_CHARS} characters of letters, digits and - _ . ~ "
            f"(got {len(token)} characters); leave it out for a random one"
        )
    return token


def is_loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def _machine_names() -> set[str]:
    names = {socket.gethostname().lower()}
    with contextlib.suppress(OSError):
        names.add(socket.getfqdn().lower())
    return names


def _hostname(host_header: str) -> str:
    """The name part of a Host header: ``[::1]:8080`` -> ``::1``, ``Localhost:80`` -> ``localhost``."""
    host = host_header.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


@dataclass(frozen=True)
class AccessPolicy:
    """The studio's access rules: its token and the names its Host header may carry."""

    token: str
    bind_host: str = "127.0.0.1"
    allow_hosts: tuple[str, ...] = ()  # more Host names (e.g. a DNS alias of this machine)
    _names: frozenset[str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = {*LOOPBACK_NAMES, self.bind_host.lower(), *(h.lower() for h in self.allow_hosts)}
        if not is_loopback(self.bind_host):
            names |= _machine_names()
        object.__setattr__(self, "_names", frozenset(names))

    def cookie_name(self, port: int) -> str:
        return f"tng-studio-token-{port}"

    def host_allowed(self, host_header: str) -> bool:
        name = _hostname(host_header)
        return name in self._names or (not is_loopback(self.bind_host) and _is_ip(name))

    def refusal(self, path: str, headers: Headers, port: int) -> str | None:
        """Why this request is refused, or None to let it through. ``path`` includes the query."""
        hosts, origins = headers.get_all("Host"), headers.get_all("Origin")
        if len(hosts) != 1 or len(origins) > 1:
            return "the request must carry one Host header and at most one Origin header"
        host = hosts[0]
        if not self.host_allowed(host):
            return (
                f"Host {host!r} is not this studio's address (a defence against DNS rebinding): open the address "
                f"`tng-studio serve` printed, or start it with --allow-host {_hostname(host)}"
            )
        if headers.get("Upgrade", "").lower() == "websocket":
            origin = origins[0] if origins else None
            if origin is not None and origin.lower() not in (f"http://{host.lower()}", f"https://{host.lower()}"):
                return f"Origin {origin!r} is not the studio's own page (http://{host}): only the studio's page may connect"
        got = self.presented_token(path, headers, port)
        if got is None:
            return "this studio needs its token: open the address `tng-studio serve` printed (it ends in ?token=...)"
        if not secrets.compare_digest(got.encode(), self.token.encode()):
            return "the token is wrong: open the address `tng-studio serve` printed (it ends in ?token=...)"
        return None

    def presented_token(self, path: str, headers: Headers, port: int) -> str | None:
        """The token a request carries: the query parameter, then the Authorization header, then the cookie."""
        query = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
        if query:
            return query[0]
        auth = headers.get("Authorization", "")
        if auth.lower().startswith("token "):
            return auth[6:].strip()
        for line in headers.get_all("Cookie"):
            cookies = http.cookies.SimpleCookie()
            try:
                cookies.load(line)
            except http.cookies.CookieError:
                continue
            morsel = cookies.get(self.cookie_name(port))
            if morsel is not None:
                return morsel.value
        return None

    def query_token_ok(self, path: str) -> bool:
        query = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
        return query is not None and secrets.compare_digest(query[0].encode(), self.token.encode())


class Gate:
    """The ``process_request`` of the studio's websockets server: :class:`AccessPolicy` first, then viser's
    own (which serves the page). A page served for a valid ``?token=`` sets the token cookie."""

    def __init__(self, policy: AccessPolicy, inner: ProcessRequest | None) -> None:
        self.policy, self.inner = policy, inner
        self._logged: set[tuple[str, str, str]] = set()
        self._lock = threading.Lock()

    def __call__(self, connection: ServerConnection, request: Request) -> Any:
        port = int(connection.local_address[1])
        reason = self.policy.refusal(request.path, request.headers, port)
        if reason is not None:
            self._log(reason, request)
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"403 Forbidden: {reason}\n")
        response = self.inner(connection, request) if self.inner is not None else None
        if isinstance(response, Response) and self.policy.query_token_ok(request.path):
            response.headers["Set-Cookie"] = f"{self.policy.cookie_name(port)}={self.policy.token}; Path=/; HttpOnly; SameSite=Strict"
        if isinstance(response, Response):
            # The address carries the token: never send it on to another site, never keep the page cached.
            response.headers["Referrer-Policy"] = "no-referrer"
            response.headers["Cache-Control"] = "no-store"
        return response

    def _log(self, reason: str, request: Request) -> None:
        """Once per reason and client: a refused page (a foreign tab) retries its websocket for ever."""
        key = (reason, request.headers.get("Origin", ""), request.headers.get("User-Agent", ""))
        with self._lock:
            first = key not in self._logged
            self._logged.add(key)
        log.log(logging.WARNING if first else logging.DEBUG, "refused %s: %s", request.path.split("?")[0], reason)


_START_LOCK = threading.Lock()


def start_viser(host: str, port: int, policy: AccessPolicy) -> viser.ViserServer:
    """A ViserServer on ``host:port`` whose every request passes :class:`Gate` first (see the module docstring)."""
    original = websockets.asyncio.server.serve
    gates: list[Gate] = []

    def serve(handler: Any, *args: Any, process_request: ProcessRequest | None = None, **kwargs: Any) -> Any:
        gates.append(Gate(policy, process_request))
        return original(handler, *args, process_request=gates[-1], **kwargs)

    with _START_LOCK:
        websockets.asyncio.server.serve = serve  # type: ignore[assignment,misc]
        try:
            server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[misc]
    if not gates or gates[-1].inner is None:
        server.stop()
        raise RuntimeError(
            f"viser {viser.__version__} did not start its server through websockets.asyncio.server.serve with a page "
            "server: the studio's access checks could not be installed, so it does not start (pin viser==1.1.1)"
        )
    return server


def studio_url(host: str, port: int, token: str) -> str:
    """The address to open: the bound host (loopback for a wildcard bind) with the token."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}/?{TOKEN_PARAM}={token}"


def policy_for(host: str, token: str | None, allow_hosts: Sequence[str] = ()) -> AccessPolicy:
    return AccessPolicy(token=checked_token(token) if token is not None else new_token(), bind_host=host, allow_hosts=tuple(allow_hosts))
