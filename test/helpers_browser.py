"""A headless Chromium on the viewer page, driven over the Chrome DevTools Protocol (CDP).

The browser test (test/viewer/test_viewer_browser.py), the pipeline benchmark's ``--viewer`` option
and the screenshot in docs/viewer.png use it: it starts the Debian ``chromium`` with a fresh
profile and every network feature that would reach outside switched off, opens the page,
evaluates JavaScript in it (``window.edgefbg``, the page's state object) and takes
screenshots. The CDP WebSocket is spoken with aiohttp's client, the library the viewer
already serves with. Offline by construction: nothing is downloaded, the browser is the
system's (``EDGEFBG_CHROMIUM`` overrides which).

    python test/helpers_browser.py http://127.0.0.1:8765/ -o shot.png --wait 5
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiohttp

CANDIDATES = ('chromium', 'chromium-browser', 'google-chrome', 'google-chrome-stable')
FLAGS = ('--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--disable-extensions', '--disable-default-apps', '--mute-audio',
         '--disable-background-timer-throttling', '--disable-renderer-backgrounding',
         '--disable-backgrounding-occluded-windows', '--remote-debugging-port=0')
"""``--no-sandbox``: Chromium refuses to run as root with its sandbox (CI runs as root)."""


class BrowserError(RuntimeError):
    """Chromium is missing, did not start, or a CDP call failed."""


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable: ``$EDGEFBG_CHROMIUM`` or the first on PATH."""
    override = os.environ.get('EDGEFBG_CHROMIUM')
    if override:
        return override if Path(override).exists() else None
    return next((p for p in map(shutil.which, CANDIDATES) if p), None)


class HeadlessPage:
    """One headless Chromium with one tab; a context manager, synchronous methods."""

    def __init__(self, width: int = 1400, height: int = 900, executable: str | None = None,
                 start_timeout: float = 60.0, nice: int = 0) -> None:
        """``nice``: niceness added to the browser's processes (0 = a user's browser)."""
        self.executable = executable or find_chromium()
        if not self.executable:
            raise BrowserError('no Chromium found (apt-get install chromium, or set '
                               'EDGEFBG_CHROMIUM)')
        self.size = (int(width), int(height))
        self.start_timeout = start_timeout
        self.nice = int(nice)
        self._profile = tempfile.TemporaryDirectory(prefix='edgefbg-chromium-')
        self._loop = asyncio.new_event_loop()
        self._ids = itertools.count(1)
        self._proc: subprocess.Popen | None = None
        self._session: aiohttp.ClientSession | None = None
        self._ws = None

    def __enter__(self) -> HeadlessPage:
        try:
            self._loop.run_until_complete(self._start())
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def pid(self) -> int | None:
        """The browser's process id (for CPU accounting)."""
        return self._proc.pid if self._proc else None

    async def _start(self) -> None:
        profile = Path(self._profile.name)
        self._proc = subprocess.Popen(
            [self.executable, *FLAGS, f'--user-data-dir={profile}',
             f'--window-size={self.size[0]},{self.size[1]}', 'about:blank'],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            preexec_fn=(lambda: os.nice(self.nice)) if self.nice > 0 else None)
        port_file = profile / 'DevToolsActivePort'
        deadline = time.monotonic() + self.start_timeout
        while not (port_file.exists() and port_file.read_text().count('\n') >= 1):
            if self._proc.poll() is not None:
                raise BrowserError(f'{self.executable} exited with {self._proc.returncode} '
                                   'before opening its DevTools port')
            if time.monotonic() > deadline:
                raise BrowserError(f'{self.executable} opened no DevTools port within '
                                   f'{self.start_timeout:g} s')
            await asyncio.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        self._session = aiohttp.ClientSession()
        while True:
            async with self._session.get(f'http://127.0.0.1:{port}/json/list') as resp:
                pages = [t for t in await resp.json(content_type=None) if t['type'] == 'page']
            if pages or time.monotonic() > deadline:
                break
            await asyncio.sleep(0.1)
        if not pages:
            raise BrowserError('Chromium has no page target')
        self._ws = await self._session.ws_connect(pages[0]['webSocketDebuggerUrl'],
                                                  max_msg_size=0)
        await self._call('Page.enable')
        await self._call('Emulation.setDeviceMetricsOverride', width=self.size[0],
                         height=self.size[1], deviceScaleFactor=1, mobile=False)

    async def _call(self, method: str, **params) -> dict:
        call_id = next(self._ids)
        await self._ws.send_str(json.dumps({'id': call_id, 'method': method, 'params': params}))
        async for msg in self._ws:
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            reply = json.loads(msg.data)
            if reply.get('id') == call_id:
                if 'error' in reply:
                    raise BrowserError(f'{method}: {reply["error"].get("message")}')
                return reply.get('result', {})
        raise BrowserError(f'{method}: the DevTools connection closed')

    def call(self, method: str, **params) -> dict:
        """One CDP command; its result."""
        return self._loop.run_until_complete(self._call(method, **params))

    def open(self, url: str) -> None:
        """Navigate the tab to ``url``."""
        self.call('Page.navigate', url=url)

    def evaluate(self, expression: str):
        """Value of a JavaScript expression in the page (JSON-able); BrowserError if it throws."""
        result = self.call('Runtime.evaluate', expression=expression, returnByValue=True,
                           awaitPromise=True)
        if 'exceptionDetails' in result:
            detail = result['exceptionDetails']
            text = detail.get('exception', {}).get('description') or detail.get('text')
            raise BrowserError(f'page threw: {text}')
        return result['result'].get('value')

    def wait_for(self, expression: str, timeout: float, period: float = 0.1):
        """Poll until ``expression`` is truthy; its value, or None after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.evaluate(expression)
            if value or time.monotonic() > deadline:
                return value or None
            time.sleep(period)

    def screenshot(self, path: str | Path) -> Path:
        """PNG of the tab's viewport."""
        data = self.call('Page.captureScreenshot', format='png')['data']
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """End the browser and remove its profile."""
        if not self._loop.is_closed():
            if self._ws is not None:
                self._loop.run_until_complete(self._ws.close())
            if self._session is not None:
                self._loop.run_until_complete(self._session.close())
            self._loop.close()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(10)
        # Chromium's helper processes (crashpad, the GPU process) can still write into the
        # profile for a moment after the browser exits: retry, then leave what remains to /tmp
        for _ in range(20):
            try:
                self._profile.cleanup()
                return
            except OSError:
                time.sleep(0.1)
        shutil.rmtree(self._profile.name, ignore_errors=True)


def main(argv=None) -> int:
    """Open a viewer page headless, wait, print its state, optionally save a screenshot."""
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument('url', help='the viewer page, e.g. http://127.0.0.1:8765/')
    p.add_argument('-o', '--out', help='PNG to write')
    p.add_argument('--wait', type=float, default=5.0, help='seconds to let the page run')
    args = p.parse_args(argv)
    try:
        with HeadlessPage() as page:
            page.open(args.url)
            time.sleep(args.wait)
            state = page.evaluate('JSON.stringify({shown: window.edgefbg.shown, '
                                  'fps: window.edgefbg.fps, draw_ms: window.edgefbg.draw_ms, '
                                  'msg_hz: window.edgefbg.msg_hz})')
            if args.out:
                page.screenshot(args.out)
    except BrowserError as exc:
        print(f'browser: {exc}', file=sys.stderr)
        return 1
    print(state)
    return 0


if __name__ == '__main__':
    sys.exit(main())
