"""The nodes start with the runtime's dependencies alone (issue 37, item 1; README, Install).

Beside a system ROS (Ubuntu 24.04, apt ROS Jazzy) a user installs only what the nodes need:
rclpy and the message packages, numpy, onnxruntime, and per node what it truly needs (mcap and
rosbags for the bag nodes, rosbags and aiohttp for the viewer, scipy for the driver's ``sim``
backend alone, which runs the digital twin). The offline pipeline's packages (torch, optuna,
matplotlib, scikit-learn, tqdm, onnx, ...) load only in ``edgefbg``.

Each check runs in a subprocess whose ``sys.meta_path`` starts with a finder that makes the
forbidden packages unimportable, as if they were not installed. The nodes' modules are imported
in order of what they may use (the forbidden set only shrinks, so each module is checked under
its own set): ``infer``, ``driver`` and ``markers`` without the bag layer, then ``recorder``
and ``player`` with mcap and rosbags, then ``viewer`` with aiohttp. ``infer`` also runs its
model and frame gate on the shipped model for one frame, and starts as a process; the driver's
``replay`` backend replays a shipped bag; its ``sim`` backend (the digital twin) needs scipy
and says so.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
OFFLINE = ('scipy', 'torch', 'optuna', 'matplotlib', 'sklearn', 'tqdm', 'onnx', 'sqlalchemy',
           'psycopg2', 'alembic', 'pandas', 'hypothesis', 'pytest')
"""Packages of the offline pipeline and of the tests: no node may import them."""
BAG = ('mcap', 'mcap_ros2', 'rosbags')
"""The bag layer: the recorder and player (and the driver's ``replay`` backend) only."""
WEB = ('aiohttp',)
"""The viewer's web server."""
OPTIONAL = ('seabreeze', 'foxglove')
"""Optional extras (the seabreeze backend, the viewer's Foxglove bridge): never imported here."""
BLOCKED = (*OFFLINE, *BAG, *WEB, *OPTIONAL)

BLOCKER = '''
import importlib.abc, sys
BLOCKED = set(%r)
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.partition('.')[0]
        if top in BLOCKED:
            raise ModuleNotFoundError(f'No module named {name!r} (blocked by the test)', name=top)
        return None
sys.meta_path.insert(0, Blocked())
'''

CHECKS = '''
import json, sys
import numpy as np
out = {}

def loaded():
    return sorted({m.partition('.')[0] for m in sys.modules} & set(%(all)r))

import edgefbg_ros.nodes.infer as infer
from edgefbg_ros.contract import SHIPPED_MODEL, wavelength_grid
from edgefbg_ros.nodes.common import find_share_file
from edgefbg_ros.runtime.frames import FrameLimits
from edgefbg_ros.runtime.gate import FrameGate
from edgefbg_ros.runtime.noise import training_noise
from edgefbg_ros.runtime.onnx_model import ShapeModel

# InferNode's model and gate, as the node builds them, and one frame through both.
cfg = infer.InferConfig()
model = ShapeModel(str(find_share_file(SHIPPED_MODEL)), providers=cfg.providers,
                   intra_op_threads=cfg.intra_op_threads)
gate = FrameGate(FrameLimits(), model.check_wavelengths, training_noise(model.metadata))
assert gate.set_wavelengths(wavelength_grid()) is None
wl = wavelength_grid()
spectra = (2000.0 + 30000.0 * np.exp(-0.5 * ((wl - wl.mean()) / 1.0) ** 2)).astype(np.float32)
triplet = np.repeat(spectra[None], 3, axis=0)

class Stamp:
    sec, nanosec = 1_700_000_000, 0

class Header:
    stamp, frame_id = Stamp(), 'fbg_base'

class Image:
    header, height, width, encoding, is_bigendian, step = Header(), 3, len(wl), '32FC1', 0, 500
    data = triplet.tobytes()

frame = gate.admit(Image(), 1_700_000_000_000_000_000)
assert not hasattr(frame, 'text'), frame.text
shape = model.predict(frame.spectra[None])
out['infer_shape'] = list(np.shape(shape))
out['infer_finite'] = bool(np.isfinite(shape).all())

import edgefbg_ros.nodes.driver as driver
from edgefbg_ros.drivers.registry import backend_class, make_backend
from edgefbg_ros.errors import ConfigError
driver.DriverConfig()
backend_class('seabreeze')
try:
    make_backend('sim')
    out['sim'] = 'started'
except ConfigError as exc:
    out['sim'] = str(exc)
import edgefbg_ros.nodes.markers as markers
markers.MarkersConfig()
out['strict'] = loaded()

BLOCKED.difference_update(%(bag)r)
import edgefbg_ros.nodes.player as player
import edgefbg_ros.nodes.recorder as recorder
from edgefbg_ros.data.bag.play import open_source
from edgefbg_ros.data.bag.record import RecorderConfig
RecorderConfig()
out['player_topics'] = sorted(open_source(%(bag_dir)r).topics)
replay = make_backend('replay', source=%(bag_dir)r, loop=False)
out['replay_spectra'] = list(replay.spectra.shape)
out['bag'] = loaded()

BLOCKED.difference_update(%(web)r)
import edgefbg_ros.nodes.viewer as viewer
viewer.ViewerConfig()
out['web'] = loaded()
print('RESULT', json.dumps(out))
'''


def _blocker(blocked) -> str:
    return BLOCKER % (sorted(blocked),)


def _run(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_the_blocker_blocks():
    r = _run(_blocker({'json'}) + 'import json')
    assert r.returncode == 1 and "No module named 'json' (blocked by the test)" in r.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_every_node_imports_with_the_runtime_dependencies_alone():
    code = _blocker(BLOCKED) + CHECKS % {
        'all': BLOCKED, 'bag': BAG, 'web': WEB,
        'bag_dir': str(REPO / 'bags' / 'setup0_session700')}
    r = _run(code)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.rpartition('RESULT ')[2])
    assert out['infer_finite'] and out['infer_shape'][0] == 1
    assert "'sim' needs the Python package 'scipy'" in out['sim']
    assert out['strict'] == []
    assert set(out['bag']) <= set(BAG) and 'mcap' in out['bag']
    assert out['player_topics'] and out['replay_spectra'][1:] == [3, 125]
    assert set(out['web']) == {*out['bag'], 'aiohttp'}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(60)
def test_infer_starts_as_a_process_without_the_offline_or_bag_packages():
    """``infer`` on the shipped model, offline and bag packages unimportable: it starts (logs
    its model), serves until SIGINT and exits 0."""
    code = (_blocker(BLOCKED) +
            'from edgefbg_ros.nodes.infer import main\nsys.exit(main())')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO,
                            env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    lines = []
    try:
        for line in proc.stdout:  # until infer has loaded and checked its model, or has exited
            lines.append(line)
            if 'model ' in line:
                break
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = ''.join(lines) + rest
    assert any('model ' in line for line in lines), text
    assert proc.returncode == 0, text
    assert 'blocked by the test' not in text
