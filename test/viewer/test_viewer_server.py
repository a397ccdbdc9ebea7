"""The viewer's web server: routes, WebSocket updates, newest-only delivery, refusals."""

import asyncio
import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import numpy as np
import pytest

from edgefbg_ros.data.bag.messages import points_to_posearray_cdr
from edgefbg_ros.viewer.server import STATIC, ViewerServer, _Client
from edgefbg_ros.viewer.state import LiveState
from edgefbg_ros.viewer.viewer_config import ViewerConfig

T0 = 1_700_000_000_000_000_000


@pytest.fixture
def served():
    state = LiveState()
    pts = np.zeros((21, 3))
    pts[:, 0] = np.linspace(0, 0.3, 21)
    state.on_shape(points_to_posearray_cdr(pts, T0), time.time_ns())
    server = ViewerServer(state, ViewerConfig(port=0, send_hz=40.0))
    url = server.start()
    yield server, url
    server.stop()


def run(coro):
    return asyncio.new_event_loop().run_until_complete(coro)


async def fetch(url):
    async with aiohttp.ClientSession() as session, session.get(url) as resp:
        return resp.status, resp.headers.get('Content-Type', ''), await resp.text()


def test_page_static_files_and_state(served):
    server, url = served
    assert re.fullmatch(r'http://127\.0\.0\.1:\d+/', url)
    status, ctype, html = run(fetch(url))
    assert status == 200 and 'text/html' in ctype and '/static/viewer.js' in html
    status, ctype, js = run(fetch(url + 'static/viewer.js'))
    assert status == 200 and 'javascript' in ctype and 'window.edgefbg' in js
    time.sleep(0.2)
    status, ctype, text = run(fetch(url + 'state.json'))
    view = json.loads(text)
    assert status == 200 and view['type'] == 'frame'
    assert view['shape']['stamp_ns'] == str(T0) and view['tip_mm'] == [300.0, 0.0, 0.0]
    assert run(fetch(url + 'static/../server.py'))[0] == 404


def test_nothing_served_comes_from_outside():
    for path in STATIC.iterdir():
        text = path.read_text()
        assert not re.search(r'(src|href)\s*=\s*["\'](https?:)?//', text), path.name
        assert 'https://' not in text and 'cdn' not in text.lower(), path.name


def test_websocket_says_hello_then_streams_frames(served):
    server, url = served

    async def session():
        async with aiohttp.ClientSession() as s, s.ws_connect(url + 'ws') as ws:
            hello = await ws.receive_json(timeout=10)
            t0, seqs = time.monotonic(), []
            while time.monotonic() - t0 < 1.0:
                msg = await ws.receive_json(timeout=10)
                if msg['type'] == 'frame' and 'seq' in msg:
                    seqs.append(msg['seq'])
            return hello, seqs

    hello, seqs = run(session())
    assert hello['type'] == 'hello' and hello['stale_s'] == 1.0 and hello['trail_s'] == 2.0
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert len(seqs) >= 10                      # 40 Hz asked; generous for a loaded machine


def test_a_slow_page_gets_only_the_newest():
    async def offer():
        client = _Client(ws=None)
        for k in range(100):
            client.offer('frame', f'frame {k}')
        client.offer('spectra', 'spectra 0')
        return client

    client = run(offer())
    assert client.pending == {'frame': 'frame 99', 'spectra': 'spectra 0'}
    assert client.skipped == 99


@pytest.mark.slow
def test_a_stalled_page_does_not_hold_back_the_others():
    """One socket completes the WebSocket handshake and then never reads; another page keeps
    receiving at the broadcast rate, and the stalled one is skipped, not queued for."""
    state = LiveState()
    big = {'type': 'frame', 'pad': 'x' * 300_000}
    state.snapshot = lambda now_ns: dict(big)
    server = ViewerServer(state, ViewerConfig(port=0, send_hz=20.0))
    url = server.start()
    host, port = url[len('http://'):-1].split(':')
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect((host, int(port)))
    stalled.sendall(b'GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
                    b'Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n'
                    b'Sec-WebSocket-Version: 13\r\n\r\n')

    async def reader():
        async with aiohttp.ClientSession() as s, s.ws_connect(url + 'ws',
                                                              max_msg_size=0) as ws:
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < 4.0:
                msg = await ws.receive_json(timeout=10)
                n += msg['type'] == 'frame'
            return n

    try:
        got = run(reader())
        skipped = [c.skipped for c in server.clients]
    finally:
        stalled.close()
        server.stop()
    assert got >= 20, f'the reading page got {got} frames in 4 s at 20 Hz'
    assert max(skipped) >= 20, f'the stalled page was not skipped: {skipped}'


def test_busy_port_is_refused_naming_it():
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        port = busy.getsockname()[1]
        server = ViewerServer(LiveState(), ViewerConfig(port=port))
        with pytest.raises(OSError, match=f'127.0.0.1:{port} \\(parameters host, port\\)'):
            server.start()


def script(name):
    path = Path(sys.executable).with_name(name)
    if not path.exists():
        pytest.skip(f'console script {name} not installed')
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize('param, message', [
    ('port:=70000', "parameter 'port' must be in [0, 65535], got 70000"),
    ('send_hz:=0.0', "parameter 'send_hz' must be > 0"),
])
def test_viewer_script_refuses_bad_parameters(param, message):
    r = subprocess.run([script('viewer'), '--ros-args', '-p', param], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f'viewer: cannot start: {message}' in r.stderr
    assert 'Traceback' not in r.stderr
