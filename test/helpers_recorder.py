"""Test helpers for the recorder, the player and the bag tools.

Small sessions written three ways (the project's BagWriter, ``rosbags``' Writer, a bare
``.mcap`` from ``mcap-ros2-support``), a node that collects raw messages, and process
helpers for the console scripts. Waits are on conditions (subscription counts, received
counts), never fixed sleeps.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from helpers_nodes import spectra
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
    wavelength_grid,
)
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.qos import QOS_RELIABLE, QOS_TRANSIENT_LOCAL
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.nodes.common import SHAPE_QOS, SPECTRA_PUB_QOS, WAVELENGTHS_QOS
from edgefbg_ros.nodes.raw_topics import message_class

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.prefix) / 'bin'
T0 = 1_700_000_000_000_000_000
TYPES = {TOPIC_SPECTRA: TYPE_SPECTRA, TOPIC_WAVELENGTHS: TYPE_WAVELENGTHS,
         TOPIC_MOCAP: TYPE_MOCAP}


def markers(i: int) -> np.ndarray:
    """A bent 30 cm fiber, different for every sample, marker 3 lost every 7th sample."""
    s = np.linspace(0.0, 0.3, 21)
    pts = np.stack([s, 0.01 * np.sin(s * 10 + i * 0.1), 0.005 * s * (i % 5)], 1)
    if i % 7 == 0:
        pts[3] = np.nan
    return pts.astype(np.float32)


def session(n: int = 40, rate_hz: float = 100.0, t0: int = T0, seed: int = 0) -> list[tuple]:
    """``(topic, msgtype, log_time_ns, cdr)`` of a calibration session in log-time order."""
    frames = spectra(seed, n)
    out = [(TOPIC_WAVELENGTHS, TYPE_WAVELENGTHS, t0, m.wavelengths_to_cdr(wavelength_grid()))]
    for i in range(n):
        stamp = t0 + int(round(i * 1e9 / rate_hz))
        out.append((TOPIC_SPECTRA, TYPE_SPECTRA, stamp, m.spectra_to_cdr(frames[i], stamp)))
        out.append((TOPIC_MOCAP, TYPE_MOCAP, stamp, m.points_to_posearray_cdr(markers(i), stamp)))
    return out


def write_bag(path: Path, msgs: list[tuple], **options) -> Path:
    """The session through the project's BagWriter."""
    with BagWriter(path, **options) as w:
        for topic, msgtype in TYPES.items():
            w.add_topic(topic, msgtype,
                        QOS_TRANSIENT_LOCAL if topic == TOPIC_WAVELENGTHS else QOS_RELIABLE)
        for topic, _, t, raw in msgs:
            w.write(topic, raw, t)
    return path


def write_rosbags_bag(path: Path, msgs: list[tuple]) -> Path:
    """The session through ``rosbags.rosbag2.Writer`` (MCAP storage, metadata version 9)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import StoragePlugin, Writer

    def qos(durability):
        inf = QosTime(9223372036, 854775807)
        return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, durability, inf, inf,
                    QosLiveliness.AUTOMATIC, inf, False)]

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cons = {t: w.add_connection(t, ty, typestore=m.TYPESTORE, offered_qos_profiles=qos(
            QosDurability.TRANSIENT_LOCAL if t == TOPIC_WAVELENGTHS else QosDurability.VOLATILE))
                for t, ty in TYPES.items()}
        for topic, _, t, raw in msgs:
            w.write(cons[topic], t, raw)
    return path


def write_bare_mcap(path: Path, n: int = 30, rate_hz: float = 100.0, t0: int = T0) -> dict:
    """A bare ``.mcap`` written by ``mcap_ros2.writer.Writer`` from dicts (no metadata, no QoS).

    Returns the stamps per topic, for comparison with what a player publishes.
    """
    from mcap_ros2.writer import Writer

    frames = spectra(1, n)
    stamps = {TOPIC_SPECTRA: [], TOPIC_WAVELENGTHS: [t0], TOPIC_MOCAP: []}
    with open(path, 'wb') as f:
        w = Writer(f)
        schemas = {ty: w.register_msgdef(ty, m.message_definition(ty)[0])
                   for ty in TYPES.values()}
        w.write_message(TOPIC_WAVELENGTHS, schemas[TYPE_WAVELENGTHS],
                        {'layout': {'dim': [], 'data_offset': 0},
                         'data': wavelength_grid().tolist()}, log_time=t0, publish_time=t0)
        for i in range(n):
            stamp = t0 + int(round(i * 1e9 / rate_hz))
            header = {'stamp': {'sec': stamp // 10**9, 'nanosec': stamp % 10**9},
                      'frame_id': 'fbg_base'}
            w.write_message(TOPIC_SPECTRA, schemas[TYPE_SPECTRA], {
                'header': header, 'height': 3, 'width': 125, 'encoding': '32FC1',
                'is_bigendian': 0, 'step': 500, 'data': frames[i].astype('<f4').tobytes()},
                log_time=stamp, publish_time=stamp)
            w.write_message(TOPIC_MOCAP, schemas[TYPE_MOCAP], {'header': header, 'poses': [
                {'position': dict(zip('xyz', map(float, p))),
                 'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}} for p in markers(i)]},
                log_time=stamp, publish_time=stamp)
            stamps[TOPIC_SPECTRA].append(stamp)
            stamps[TOPIC_MOCAP].append(stamp)
        w.finish()
    return stamps


def reliable(depth: int = 10000, latched: bool = False) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


class RecorderFeeder(Node):
    """Publishes spectra + mocap at 500 Hz from a timer and keeps the recorder's diagnostics."""

    def __init__(self, ctx):
        super().__init__('recorder_feeder', context=ctx, use_global_arguments=False)
        self.pub = self.create_publisher(Image, TOPIC_SPECTRA, SPECTRA_PUB_QOS)
        self.pub_mocap = self.create_publisher(PoseArray, TOPIC_MOCAP, SHAPE_QOS)
        wl = self.create_publisher(Float32MultiArray, TOPIC_WAVELENGTHS, WAVELENGTHS_QOS)
        wl.publish(m.wavelengths_to_cdr(wavelength_grid()))
        self.frames = spectra(5, 16)
        self.sent = 0
        self.running = False
        self.diag: dict = {}
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, reliable())
        self.create_timer(0.002, self._tick)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name == 'recorder':
                self.diag = {kv.key: kv.value for kv in s.values}

    def _tick(self):
        if not self.running:
            return
        t = T0 + self.sent * 2_000_000
        self.pub.publish(m.spectra_to_cdr(self.frames[self.sent % 16], t))
        self.pub_mocap.publish(m.points_to_posearray_cdr(markers(self.sent), t))
        self.sent += 1

    def connected(self):
        return matched_both_ways({TOPIC_SPECTRA: self.pub, TOPIC_MOCAP: self.pub_mocap},
                                 self.diag, [TOPIC_SPECTRA, TOPIC_MOCAP])


def matched_both_ways(pubs: dict, recorder_values: dict, topics) -> bool:
    """Each of ``topics``: our writer sees the recorder's reader *and* the recorder's reader
    has matched a writer (its ``TOPIC publishers`` diagnostic). DDS matches each end on its
    own; a volatile reader that matches after a burst started drops the burst.
    """
    return all(pubs[t].get_subscription_count() > 0
               and int(recorder_values.get(f'{t} publishers', 0)) > 0 for t in topics)


class Collector(Node):
    """Subscribes raw to ``topics`` (reliable; transient local for the wavelengths)."""

    def __init__(self, context, topics: dict[str, str], name: str = 'collector') -> None:
        super().__init__(name, context=context, use_global_arguments=False)
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        self.subs = {t: self.create_subscription(
            message_class(ty), t, self.got[t].append,
            reliable(latched=t == TOPIC_WAVELENGTHS), raw=True) for t, ty in topics.items()}

    def count(self, topic: str) -> int:
        return len(self.got[topic])


def env() -> dict:
    e = dict(os.environ)
    e['PYTHONUNBUFFERED'] = '1'
    return e


def start(script: str, *params: str, params_file: Path | None = None,
          **popen) -> subprocess.Popen:
    """A console script of the package with ``-p`` parameters ``name:=value``."""
    args = [str(BIN / script), '--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(), **popen)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 30.0) -> tuple[int, str]:
    """Send ``sig`` (None = just wait), return exit code and stderr."""
    if sig is not None and proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f'{proc.args[0]} did not exit within {timeout} s: {err}') from None
    return proc.returncode, err


def wait_for(cond, timeout: float = 30.0, what='condition', executor=None) -> None:
    """Spin ``executor`` (or poll) until ``cond()``; fail naming ``what``.

    ``what`` may be a callable returning the text, so the failure can say what was seen at
    the moment of the timeout (counts, process states).
    """
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            text = what() if callable(what) else what
            raise AssertionError(f'timed out after {timeout} s waiting for {text}')
        if executor is not None:
            executor.spin_once(timeout_sec=0.02)
        else:
            time.sleep(0.01)


def process_report(procs: dict[str, subprocess.Popen], tail: int = 2000) -> str:
    """State of each process and its stderr's tail; stops those still alive (SIGINT, then kill).

    For a test that timed out: the stderr of a live process can only be read once it exits.
    """
    lines = []
    for name, proc in procs.items():
        alive = proc.poll() is None
        if alive:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        except ValueError:  # streams already read by an earlier communicate()
            err = ''
        state = 'was alive' if alive else f'had exited with {proc.returncode}'
        lines.append(f'{name} {state}; stderr tail: {(err or "")[-tail:]!r}')
    return '\n'.join(lines)
