"""The viewer's web server (aiohttp): the page, its static files and a WebSocket of updates.

It runs its own asyncio loop on a thread of the viewer process, so the ROS executor and the
page never wait on each other. One broadcaster builds the view model
(:meth:`LiveState.snapshot`) ``send_hz`` times a second and serialises it once; each
connected page has a sender that holds at most one pending message per kind (``frame``,
``spectra``) and replaces it when a newer one comes. A slow or stalled tab therefore only
ever receives the newest state and costs the pipeline nothing; the frames it missed are
counted as ``skipped``. Routes: ``/`` (the page), ``/static/*``, ``/ws`` (updates; the first
message is ``hello`` with the settings the page needs), ``/state.json`` (the newest view
model, for scripts and ``curl``).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path

from aiohttp import WSMsgType, web

from edgefbg_ros.viewer.state import LiveState
from edgefbg_ros.viewer.viewer_config import ViewerConfig

STATIC = Path(__file__).resolve().parent / 'static'


class _Client:
    """One page: the newest message per kind, sent as soon as the previous send is done."""

    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.pending: dict[str, str] = {}
        self.wake = asyncio.Event()
        self.sent = 0
        self.skipped = 0

    def offer(self, kind: str, text: str) -> None:
        if kind in self.pending:
            self.skipped += 1
        self.pending[kind] = text
        self.wake.set()

    async def run(self) -> None:
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            batch, self.pending = self.pending, {}
            try:
                for text in batch.values():
                    await self.ws.send_str(text)
                    self.sent += 1
            except (ConnectionError, RuntimeError):
                return


class ViewerServer:
    """Serves ``state`` over HTTP on ``config.host:config.port`` from a background thread."""

    def __init__(self, state: LiveState, config: ViewerConfig | None = None,
                 clock=time.time_ns) -> None:
        self.state = state
        self.config = config or state.config
        self.clock = clock
        self.clients: set[_Client] = set()
        self.url = ''
        self.frames = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._stopped: asyncio.Event | None = None
        self._newest = '{}'

    # -- lifecycle -----------------------------------------------------------------------

    def start(self, timeout: float = 10.0) -> str:
        """Bind and serve; return the page's URL. OSError names host:port when binding fails."""
        ready = threading.Event()
        failure: list[BaseException] = []

        def main() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self._serve(ready))
            except BaseException as exc:  # reported to start() below, the thread just ends
                failure.append(exc)
                ready.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=main, name='viewer-http', daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise RuntimeError(f'viewer: the web server did not start within {timeout:g} s')
        if failure:
            exc = failure[0]
            raise OSError(f'cannot serve on {self.config.host}:{self.config.port} '
                          f'(parameters host, port): {exc}') from None
        return self.url

    def stop(self, timeout: float = 5.0) -> None:
        """Close every page and the listening socket; wait for the thread."""
        if self._loop is None or self._stopped is None or self._loop.is_closed():
            return
        try:
            self._loop.call_soon_threadsafe(self._stopped.set)
        except RuntimeError:
            return
        if self._thread is not None:
            self._thread.join(timeout)

    async def _serve(self, ready: threading.Event) -> None:
        self._stopped = asyncio.Event()
        app = web.Application()
        app.router.add_get('/', self._index)
        app.router.add_get('/ws', self._websocket)
        app.router.add_get('/state.json', self._state_json)
        app.router.add_static('/static/', STATIC, follow_symlinks=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.config.host, int(self.config.port))
        await site.start()
        host, port = self._runner.addresses[0][:2]
        shown = f'[{host}]' if ':' in host else host
        self.url = f'http://{shown}:{port}/'
        ready.set()
        broadcaster = asyncio.create_task(self._broadcast())
        try:
            await self._stopped.wait()
        finally:
            broadcaster.cancel()
            for client in list(self.clients):
                await client.ws.close()
            await self._runner.cleanup()

    # -- handlers ------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / 'index.html')

    async def _state_json(self, request: web.Request) -> web.Response:
        return web.Response(text=self._newest, content_type='application/json')

    def hello(self) -> str:
        """The first message on a new WebSocket: the settings the page needs."""
        cfg = self.config
        return json.dumps({'type': 'hello', 'send_hz': cfg.send_hz, 'stale_s': cfg.stale_s,
                           'trail_s': cfg.trail_s, 'spectra_hz': cfg.spectra_hz})

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        client = _Client(ws)
        client.offer('hello', self.hello())
        client.offer('frame', self._newest)
        self.clients.add(client)
        sender = asyncio.create_task(client.run())
        try:
            async for msg in ws:
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(client)
            sender.cancel()
        return ws

    # -- broadcasting --------------------------------------------------------------------

    def _tick(self, spectra_seq: int | None) -> int | None:
        """Push the newest view model; with ``spectra_seq``, also a triplet newer than it."""
        view = self.state.snapshot(self.clock())
        view['seq'] = self.frames
        view['clients'] = [{'sent': c.sent, 'skipped': c.skipped} for c in self.clients]
        self.frames += 1
        self._newest = text = json.dumps(view)
        for client in self.clients:
            client.offer('frame', text)
        if spectra_seq is None:
            return None
        seq, spectra = self.state.spectra_view(spectra_seq)
        if spectra is not None:
            text = json.dumps(spectra)
            for client in self.clients:
                client.offer('spectra', text)
        return seq

    async def _broadcast(self) -> None:
        period = 1.0 / self.config.send_hz
        spectra_period = 1.0 / self.config.spectra_hz
        loop = asyncio.get_running_loop()
        spectra_seq, next_spectra = 0, loop.time()
        next_tick = loop.time()
        while True:
            now = loop.time()
            if now >= next_spectra:
                spectra_seq = self._tick(spectra_seq)
                next_spectra = max(next_spectra + spectra_period, now)
            else:
                self._tick(None)
            next_tick = max(next_tick + period, loop.time())
            await asyncio.sleep(next_tick - loop.time())
