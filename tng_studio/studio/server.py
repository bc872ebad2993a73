"""The studio application: one viser server, one simulator loop, one job runner, and the tabs.

Threads: viser runs its callbacks in a thread pool; the simulator runs on its own thread
(:class:`~tng_studio.studio.sim_loop.SimLoop`) and is reached only through ``loop.call``/``loop.drive``;
a UI ticker refreshes counters, job progress and plots a few times a second. The drive lock and each
panel's own state are guarded by locks.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from sim.world import World, load_world
from tng_studio.errors import UsageError
from tng_studio.job_kinds import studio_runner
from tng_studio.jobs import JobRunner
from tng_studio.projects import project_path
from tng_studio.store import ProjectStore
from tng_studio.studio import assets
from tng_studio.studio.access import AccessPolicy, is_loopback, policy_for, start_viser, studio_url
from tng_studio.studio.callbacks import NoteColor, notify
from tng_studio.studio.scene import WorldScene
from tng_studio.studio.sim_loop import SimLoop
from tng_studio.studio.tabs import Panel, TabSpec, default_tabs

if TYPE_CHECKING:
    from tng_studio.studio.changes import ProjectChanges
    from tng_studio.studio.floor_clicks import FloorClicks
    from tng_studio.studio.uploads import LimitedUploads

log = logging.getLogger(__name__)

DEMO_PROJECT = "demo"
TICK_HZ = 5.0  # counters, job progress and plots (charts stay at or below 10 Hz)
# A page whose connection viser has not registered, that sent input this long ago and still is not
# registered, is closed so that it reconnects (see Connections). A healthy page registers before the
# operator can act on it: its camera message is due 50 ms after it connects (seen 4 s late under load).
STRANDED_GRACE_S = 3.0


@dataclass(frozen=True)
class StudioConfig:
    """How ``tng-studio serve`` runs. ``world`` None: the project's world (``office`` for a new one)."""

    project: str = DEMO_PROJECT
    world: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080  # 0: any free port (tests)
    root: Path | None = None  # the project folder; default: projects/<project> (or under $TNG_PROJECTS)
    display_fps: int = 30
    start: str | None = None  # the robot's start pose name (default: the world's first)
    build_demo: bool = False  # an empty project is filled by the expert and trained (serve's default demo)
    demo_routes: tuple[str, ...] | None = None  # routes the expert records for it (default: all of the world's)
    demo_passes: int = 3
    token: str | None = None  # the access token (None: a random one, made at start)
    allow_hosts: tuple[str, ...] = ()  # more names the Host header may carry (see access.py)
    ray: str | None = None  # a Ray cluster for training jobs and experiments (tng_studio.ray_cluster); None: local processes


def host_warning(host: str) -> str | None:
    """A warning for a host that is not loopback: the studio is then reachable from the network."""
    if is_loopback(host):
        return None
    return (
        f"WARNING: --host {host} makes the studio reachable from other machines. Only the token in the printed address "
        "lets a browser in, and traffic is plain HTTP: anyone on this network who sees the address (or the traffic) can "
        "drive the robot and edit or delete the project. Prefer the default --host 127.0.0.1 with an SSH tunnel "
        "(ssh -L 8080:127.0.0.1:8080 this-machine); use this only on a trusted network."
    )


class DriveLock:
    """One client drives at a time. The first to drive takes the free lock; another client must take
    it over explicitly; a client that disconnects lets it go."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None
        self.changed: list[Callable[[int | None], None]] = []

    @property
    def holder(self) -> int | None:
        return self._holder

    def acquire(self, client_id: int) -> bool:
        """True if ``client_id`` holds the lock now (taking it if free)."""
        with self._lock:
            if self._holder is not None:
                if self._holder != client_id:  # (a held button asks ten times a second)
                    log.debug("drive lock: client %s refused: client %s holds it", client_id, self._holder)
                return self._holder == client_id
            self._holder = client_id
        log.info("drive lock: client %s took it (it was free)", client_id)
        self._notify()
        return True

    def take_over(self, client_id: int) -> int | None:
        """Give the lock to ``client_id``; returns the previous holder."""
        with self._lock:
            before, self._holder = self._holder, client_id
        if before != client_id:
            log.info("drive lock: client %s took it over from %s", client_id, "nobody" if before is None else f"client {before}")
            self._notify()
        return before

    def release(self, client_id: int) -> None:
        with self._lock:
            if self._holder != client_id:
                return
            self._holder = None
        log.info("drive lock: released by client %s, who left", client_id)
        self._notify()

    def _notify(self) -> None:
        for fn in self.changed:
            fn(self._holder)


class Connections:
    """The studio's view of viser's websocket connections: it logs each one's start and end (with
    the close frames, e.g. ``1011 'keepalive ping timeout'``: the page answered no ping for 20 s),
    and reconnects a page stranded on a connection viser never registered.

    viser 1.1.1 registers a connection as a client (``on_client_connect``, ``get_clients``) only when
    its page sends its first camera message, and until then drops every GUI event from it (button
    holds and clicks, hotkeys, scene clicks: ``GuiApi._resolve_client`` finds no client). The page
    sends that message when its websocket state *changes* to connected. A reconnect can skip that:
    while disconnected the page retries every second, and a retry already queued when a socket opens
    makes its websocket worker close that socket and open another, whose "connected" changes no
    state. That page is connected and shows the studio live (broadcasts reach every connection), but
    its operator is ignored for good, silently: posting that retry to a connected page's worker
    (tests/studio_page.py, ``retry_socket``) leaves it saying "driving: nobody" with Forward held.

    viser's message handlers run for every connection, so this sees the input viser drops, and closes
    a connection that sent some and is still unregistered ``STRANDED_GRACE_S`` later: the page then
    reconnects the ordinary way (closed, reconnecting, connected) and registers. What it sent on the
    stranded connection is lost; the operator's next press works.
    """

    EVENTS = ("GuiUpdateMessage", "GuiButtonHoldMessage", "CommandTriggerMessage", "ScenePointerMessage")

    def __init__(self, server: viser.ViserServer, grace_s: float = STRANDED_GRACE_S) -> None:
        from viser import _messages

        self.server, self.grace_s = server, grace_s
        self._websock: Any = getattr(server, "_websock_server", None)
        self._open: dict[int, tuple[Any, float]] = {}  # connection id -> (websocket, when it opened); event loop only
        self._checking: set[int] = set()
        self.closed_stranded: list[int] = []  # the connections closed for it
        classes = [getattr(_messages, name, None) for name in self.EVENTS]
        if self._websock is None or not hasattr(self._websock, "_live_connections") or None in classes:
            log.warning(
                "viser %s is not the version the studio was written for (1.1.1): connections are not logged, and a page "
                "stranded on a connection viser never registered is not reconnected",
                viser.__version__,
            )
            self._websock = None
            return
        self._websock.on_client_connect(self._opened)
        self._websock.on_client_disconnect(self._closed)
        for cls in classes:
            self._websock.register_handler(cls, self._on_input)

    def stranded(self) -> list[int]:
        """Ids of the open connections viser has not registered (a healthy page's, for its first moments)."""
        if self._websock is None:
            return []
        clients = self.server.get_clients()
        return [cid for cid in list(self._websock._live_connections) if cid not in clients]

    # ---- on viser's event loop ------------------------------------------------------------

    def _opened(self, conn: Any) -> None:
        websocket = self._websock._live_connections.get(conn.client_id)
        self._open[conn.client_id] = (websocket, time.monotonic())
        log.info("connection %s opened from %s", conn.client_id, _address(websocket))

    def _closed(self, conn: Any) -> None:
        websocket, opened = self._open.pop(conn.client_id, (None, time.monotonic()))
        protocol = getattr(websocket, "protocol", None)
        log.info(
            "connection %s closed after %.1f s: the studio sent %s, the page sent %s; last ping round trip %.3f s",
            conn.client_id,
            time.monotonic() - opened,
            _close_frame(getattr(protocol, "close_sent", None)),
            _close_frame(getattr(protocol, "close_rcvd", None)),
            getattr(websocket, "latency", float("nan")),
        )

    def _on_input(self, client_id: int, message: object) -> None:
        # Runs for every GUI event of every connection: cheap unless the connection is unregistered.
        if client_id in self._checking or client_id in self.server.get_clients():
            return
        self._checking.add(client_id)
        log.info("connection %s sent %s before viser registered it: viser ignores it", client_id, type(message).__name__)
        asyncio.get_running_loop().call_later(self.grace_s, self._check, client_id, type(message).__name__)

    def _check(self, client_id: int, what: str) -> None:
        self._checking.discard(client_id)
        websocket = self._websock._live_connections.get(client_id)
        if websocket is None or client_id in self.server.get_clients():
            return
        log.warning(
            "connection %s: its page sent %s, but viser has not registered it %.0f s later (the page never sent its camera "
            "message) and ignores its input: closing it so that the page reconnects",
            client_id,
            what,
            self.grace_s,
        )
        self.closed_stranded.append(client_id)
        asyncio.get_running_loop().create_task(websocket.close(4000, "never registered: reconnect"))


def _address(websocket: Any) -> str:
    try:
        host, port = websocket.remote_address[:2]
    except Exception:
        return "?"
    return f"{host}:{port}"


def _close_frame(frame: Any) -> str:
    return "no close frame" if frame is None else f"{frame.code} {frame.reason!r}"


@dataclass
class Studio:
    """A running studio. Build with :meth:`start`; stop with :meth:`close`."""

    config: StudioConfig
    server: viser.ViserServer
    store: ProjectStore
    world: World
    loop: SimLoop
    runner: JobRunner
    scene: WorldScene
    access: AccessPolicy
    lock: DriveLock = field(default_factory=DriveLock)
    panels: dict[str, Panel] = field(default_factory=dict)
    floor: FloorClicks = field(init=False)  # clicks on the 3D view's floor (built with the panels)
    connections: Connections = field(init=False)  # viser's websocket connections (built with the panels)
    uploads: LimitedUploads = field(init=False)  # upload buttons with a size limit (built with the panels)
    changes: ProjectChanges = field(init=False)  # the project's revision: panels re-read it when it moves
    _stop: threading.Event = field(default_factory=threading.Event)
    _ticker: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """The address to open, with the access token (``http://127.0.0.1:8080/?token=...``)."""
        return studio_url(self.config.host, self.port, self.access.token)

    @classmethod
    def start(cls, config: StudioConfig, tabs: Sequence[TabSpec] | None = None) -> Studio:
        root = config.root or project_path(config.project)
        if (root / "project.db").exists():
            store = ProjectStore.open(root)
            if config.world is not None and config.world != store.world:
                message = (
                    f"--world {config.world}: project {store.name!r} was taught in world {store.world!r}; "
                    f"use --world {store.world} or another --project"
                )
                store.close()
                raise UsageError(message)
        else:
            store = ProjectStore.create(root, config.world or "office")
        try:
            world = load_world(store.world)
            access = policy_for(config.host, config.token, config.allow_hosts)
            server = _start_server(config.host, config.port, access)
        except BaseException:
            store.close()
            raise
        assets.apply_theme(server)
        scene = WorldScene(server, world)
        loop = SimLoop(store, world, display_fps=config.display_fps, start=config.start)
        try:
            runner = studio_runner(store.root, config.ray)
            loop.start()
        except BaseException:
            server.stop()
            store.close()
            raise
        studio = cls(config, server, store, world, loop, runner, scene, access)
        studio._build(tabs if tabs is not None else default_tabs())
        return studio

    def _build(self, tabs: Sequence[TabSpec]) -> None:
        from tng_studio.studio.changes import ProjectChanges
        from tng_studio.studio.checklist_panel import ChecklistPanel
        from tng_studio.studio.floor_clicks import FloorClicks
        from tng_studio.studio.live_panel import LivePanel
        from tng_studio.studio.uploads import LimitedUploads

        gui = self.server.gui
        self.changes = ProjectChanges(self.store.root)
        self.connections = Connections(self.server)
        self.floor = FloorClicks(self.server)
        self.uploads = LimitedUploads(self.server)
        self.panels["live"] = LivePanel(self)
        if self.config.build_demo:
            from tng_studio.studio.demo_panel import DemoBuilder

            self.panels["demo"] = DemoBuilder(self)
        group = gui.add_tab_group()
        for spec in tabs:
            with group.add_tab(spec.label, spec.icon):
                self.panels[spec.label] = spec.build(self)
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(assets.help_markdown())
        self.panels["checklist"] = ChecklistPanel(self)  # placed above the tabs (its own GUI order)

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            log.info("client %s connected", client.client_id)
            self.frame_view(client)

        @self.server.on_client_disconnect
        def _(client: viser.ClientHandle) -> None:
            log.info("client %s disconnected", client.client_id)
            if self.lock.holder == client.client_id:
                self.loop.stop_driving()
            self.lock.release(client.client_id)

        self._ticker = threading.Thread(target=self._tick, name="tng-ui-ticker", daemon=True)
        self._ticker.start()

    def frame_view(self, client: viser.ClientHandle) -> None:
        """Turn ``client``'s 3D view to show the whole world beside the controls and the camera window."""
        from tng_studio.studio.framing import frame_world
        from tng_studio.studio.live_panel import CAMERA_WINDOW_COVERS
        from tng_studio.studio.scene import CUTAWAY_WALL_M

        camera = client.camera
        framing = frame_world(
            (float(self.world.size[0]), float(self.world.size[1])),
            CUTAWAY_WALL_M,
            (camera.image_width, camera.image_height),
            camera.fov,
            assets.CONTROLS_PX,
            CAMERA_WINDOW_COVERS,
        )
        with client.atomic():
            camera.position = framing.position
            camera.look_at = framing.look_at

    def _tick(self) -> None:
        period = 1.0 / TICK_HZ
        while not self._stop.wait(period):
            try:
                self.changes.poll(self.panels_changed)
            except Exception:
                log.exception("watching the project for changes failed")
            for name, panel in list(self.panels.items()):
                try:
                    panel.tick()
                except Exception:
                    log.exception("refreshing the %s panel failed", name)

    def panels_changed(self, select: str | None = None) -> None:
        """The project changed (a pass, a mark, an edge, a name, a model): every panel re-reads it."""
        revision = self.changes.current()
        for name, panel in list(self.panels.items()):
            try:
                panel.refresh(select)
            except Exception:
                log.exception("refreshing the %s panel failed", name)
        self.changes.shown(revision)

    def broadcast(self, title: str, body: str, color: NoteColor = "red") -> None:
        for client in self.server.get_clients().values():
            notify(client, title, body, color)

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2)
        self.loop.close()
        for panel in self.panels.values():
            close = getattr(panel, "close", None)
            if close is not None:
                close()
        self.runner.close()
        self.changes.close()
        self.server.stop()
        self.store.close()

    def wait(self) -> None:
        """Block until interrupted (Ctrl+C)."""
        try:
            while not self._stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass


def _start_server(host: str, port: int, access: AccessPolicy) -> viser.ViserServer:
    server = start_viser(host, port, access)
    got = server.get_port()
    if port != 0 and got != port:
        # viser quietly moves to the next free port; a studio at an unexpected address is a trap
        # (an old studio may still be running on the asked one).
        server.stop()
        raise UsageError(
            f"port {port} on {host} is busy (another program — perhaps another studio — is listening there); "
            f"stop it, or choose another port with --port (e.g. --port {got})"
        )
    return server
