"""The viewer's HTTP server (aiohttp): one run's page on ``http://127.0.0.1:PORT/``.

Contract:

- Binds to 127.0.0.1 only, and answers only requests whose ``Host`` is that address (or
  ``localhost``) on its port, so another site cannot read it through DNS rebinding.
- Serves exactly: ``/`` (the page), ``/view.js``, ``/view.css`` (package data, read once), and the
  run's data: ``/run.json?from=I`` (``RunStore.snapshot``: the info and the frames from index I)
  and ``/events?from=I`` (a Server-Sent Events stream: one message, the same JSON as
  ``run.json`` but with the info only in the stream's first message that has it, each time frames arrive, the status changes or the run ends; ``id:`` is the frame
  count, so a reconnecting ``EventSource`` resumes where it was). Everything else is 404. No file
  path from a request ever reaches the file system.
- Does no work per drawn frame: a replay's ``run.json`` is serialised once; live frames once each
  as they arrive. The page does all drawing.
- ``ViewServer.start()`` runs the server on an event loop in a daemon thread and returns the URL
  once it listens; ``stop()`` ends the event streams and the server (idempotent).

Entry points: ``serve_replay(run_dir, port)``, ``start_live_view(endpoint, run_id, run_dir, port)``
(what ``shoal run --view`` calls) and ``view_forever`` (the ``shoal view`` command).
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Callable, Optional

from aiohttp import web

from coordinator.view.live import LiveFeed
from coordinator.view.replay import RunDirError, load_run
from coordinator.view.store import RunStore

HOST = "127.0.0.1"
ASSETS = {"/": ("index.html", "text/html"), "/view.js": ("view.js", "text/javascript"),
          "/view.css": ("view.css", "text/css")}
_HEADERS = {"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
            "Content-Security-Policy": "default-src 'self'; img-src 'self' data:",
            "Referrer-Policy": "no-referrer"}


def _assets() -> dict[str, tuple[bytes, str]]:
    base = resources.files("coordinator.view") / "static"
    return {route: ((base / name).read_bytes(), ctype) for route, (name, ctype) in ASSETS.items()}


def _start_index(request: web.Request) -> int:
    raw = request.headers.get("Last-Event-ID") or request.query.get("from", "0")
    try:
        return max(0, int(raw))
    except ValueError:
        raise web.HTTPBadRequest(text="from must be an integer") from None


class ViewServer:
    """The page and one run's data on 127.0.0.1:``port`` (0: a free port)."""

    def __init__(self, make_store: Callable[[], RunStore], port: int = 0):
        self._make_store = make_store
        self.port = port
        self.store: Optional[RunStore] = None
        self.loop: Optional[asyncio.AbstractEventLoop] = None
        self._assets = _assets()
        self._runner: Optional[web.AppRunner] = None
        self._thread: Optional[threading.Thread] = None
        self._ready = threading.Event()
        self._error: Optional[BaseException] = None
        self._on_stop: list[Callable[[], None]] = []

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/"

    # -- app -----------------------------------------------------------------------------
    def _app(self) -> web.Application:
        server = self

        @web.middleware
        async def guard(request: web.Request, handler):
            if request.host not in (f"{HOST}:{server.port}", f"localhost:{server.port}"):
                raise web.HTTPForbidden(text="wrong host")
            resp = await handler(request)
            if not resp.prepared:  # an event stream sent its headers already
                resp.headers.update(_HEADERS)
            return resp

        app = web.Application(middlewares=[guard])
        for route in ASSETS:
            app.router.add_get(route, self._asset)
        app.router.add_get("/run.json", self._run_json)
        app.router.add_get("/events", self._events)
        return app

    async def _asset(self, request: web.Request) -> web.Response:
        body, ctype = self._assets[request.path]
        return web.Response(body=body, content_type=ctype, charset="utf-8")

    async def _run_json(self, request: web.Request) -> web.Response:
        return web.Response(body=self.store.snapshot(_start_index(request)), content_type="application/json")

    async def _events(self, request: web.Request) -> web.StreamResponse:
        store = self.store
        sent = _start_index(request)
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", **_HEADERS})
        await resp.prepare(request)
        status, info_sent = None, False
        try:
            while not store.closed:
                if store.count > sent or store.status != status or store.end is not None:
                    msg = store.snapshot(sent, with_info=not info_sent).decode()
                    info_sent = info_sent or store.info_json is not None
                    sent, status = store.count, store.status
                    await resp.write(f"id: {sent}\ndata: {msg}\n\n".encode())
                    if store.end is not None:
                        break
                await store.wait_change()
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        return resp

    # -- lifecycle -----------------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> str:
        """Listen and return the URL; raises ``OSError`` if the port cannot be bound."""
        self._thread = threading.Thread(target=self._serve, name="shoal-view", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("the view server did not start")
        if self._error is not None:
            raise self._error
        return self.url

    def _serve(self) -> None:
        loop = self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._listen())
        except BaseException as e:  # noqa: BLE001 - reported by start()
            self._error = e
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(self._runner.cleanup())
            loop.close()

    async def _listen(self) -> None:
        self.store = self._make_store()
        self._runner = web.AppRunner(self._app(), access_log=None, shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, HOST, self.port, reuse_address=False)
        await site.start()
        self.port = self._runner.addresses[0][1]  # the host guard reads it per request

    def on_stop(self, fn: Callable[[], None]) -> None:
        self._on_stop.append(fn)

    def stop(self) -> None:
        for fn in self._on_stop:
            fn()
        self._on_stop = []
        loop, thread = self.loop, self._thread
        if loop is None or thread is None or not thread.is_alive():
            return
        loop.call_soon_threadsafe(self._shutdown)
        thread.join(10.0)

    def _shutdown(self) -> None:
        if self.store is not None:
            self.store.close()
        self.loop.call_later(0.05, self.loop.stop)


def serve_replay(run_dir: Path | str, port: int = 0) -> ViewServer:
    """Load ``RUN_DIR/ticks.log`` (``RunDirError`` if it cannot be replayed) and serve its page;
    returns the started server (``server.url``, ``server.stop()``)."""
    store = RunStore.from_replay(load_run(run_dir))  # serialised here, before the server starts
    server = ViewServer(lambda: store, port)
    server.start()
    return server


def live_target(run_dir: Path | str) -> tuple[str, str, Optional[str]]:
    """(endpoint, run id, the observer's zenoh config or None) from ``RUN_DIR/live.json``,
    written by the processes runtime at start."""
    path = Path(run_dir) / "live.json"
    if not path.is_file():
        raise RunDirError(f"{path} not found: give --live ENDPOINT and --run-id, or a run directory "
                          "of a processes run")
    try:
        data = json.loads(path.read_text())
        return str(data["endpoint"]), str(data["run_id"]), data.get("zenoh_config")
    except (ValueError, KeyError, TypeError) as e:
        raise RunDirError(f"{path}: malformed ({e})") from None


def start_live_view(endpoint: Optional[str], run_id: Optional[str] = "*", run_dir: Optional[Path | str] = None,
                    port: int = 0, *, config_path: Optional[Path | str] = None) -> tuple[str, Callable[[], None]]:
    """Serve a live view of run ``run_id`` on the zenoh router at ``endpoint`` and return
    ``(url, stop)``. ``run_id="*"``: the first run heard on that router. ``run_dir``: the run's
    directory, read for what the stream missed (see ``coordinator.view.live``); with
    ``endpoint=None`` the endpoint and run id come from ``RUN_DIR/live.json``. ``config_path``: a
    zenoh client config for the viewer's session. When the run's end record arrives the page
    becomes its replay; ``stop()`` closes the session and the server."""
    if endpoint is None:
        if run_dir is None:
            raise ValueError("a live view needs an endpoint or a run directory with live.json")
        endpoint, found, observer = live_target(run_dir)
        run_id = run_id if run_id not in (None, "*") else found
        config_path = config_path if config_path is not None else observer  # the read-only identity
    run_id = run_id or "*"
    if not re.match(r"[a-z][a-z0-9-]*/\S+\Z", endpoint):
        raise ValueError(f"endpoint must look like tcp/127.0.0.1:7447, got {endpoint!r}")
    holder: dict[str, LiveFeed] = {}

    def make_store() -> RunStore:
        store = RunStore(live=True, status="starting")
        feed = LiveFeed(store, asyncio.get_running_loop(), endpoint, run_id,
                        Path(run_dir) if run_dir is not None else None,
                        Path(config_path) if config_path is not None else None)
        holder["feed"] = feed
        feed.start()
        return store

    server = ViewServer(make_store, port)
    server.on_stop(lambda: holder["feed"].stop(wait_s=3.0) if "feed" in holder else None)
    url = server.start()
    return url, server.stop


def view_forever(run_dir: Optional[str], *, live: Optional[str] = None, run_id: str = "*", port: int = 0,
                 open_browser: bool = False, zenoh_config: Optional[str] = None) -> int:
    """``shoal view``: serve until Ctrl-C. ``live=None``: replay ``run_dir``; ``live=""``: live, the
    endpoint and run id from ``RUN_DIR/live.json``; otherwise live from router ``live``."""
    if live is None:
        if run_dir is None:
            raise ValueError("give a run directory (or --live ENDPOINT)")
        try:
            server = serve_replay(run_dir, port)
        except OSError as e:
            raise ValueError(f"cannot listen on {HOST}:{port}: {e}") from None
        url, stop = server.url, server.stop
    else:
        if live and run_dir is None and Path(live).is_dir():  # `shoal view --live RUN_DIR`
            live, run_dir = "", live
        try:
            url, stop = start_live_view(live or None, run_id, run_dir, port, config_path=zenoh_config)
        except OSError as e:
            raise ValueError(f"cannot listen on {HOST}:{port}: {e}") from None
    print(f"shoal view: {url}  (Ctrl-C stops)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        stop()
    return 0
