"""The recorder after kill -9, on a full disk, and with an output it cannot write.

``kill -9`` leaves an ``.mcap`` without footer and no ``metadata.yaml``; ``edgefbg bag repair``
must recover at least every message the recorder had acknowledged as flushed (its
``/diagnostics`` ``flushed`` value just before the kill), as a contiguous prefix of what was
published. A file-size limit (``RLIMIT_FSIZE``; Python ignores SIGXFSZ, so writes fail with
EFBIG as they would with ENOSPC) makes the disk "full" mid-recording.
"""

import os
import resource
import signal

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from helpers_contract import assert_honours_contract
from helpers_nodes import make_executor, ros_context, spectra
from helpers_recorder import T0, markers, reliable, start, stop, wait_for
from rclpy.node import Node
from sensor_msgs.msg import Image

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import TOPIC_MOCAP, TOPIC_SPECTRA, TOPIC_WAVELENGTHS, wavelength_grid
from edgefbg_ros.data import messages as m
from edgefbg_ros.data.bag_reader import read_messages
from edgefbg_ros.nodes.common import SHAPE_QOS, SPECTRA_PUB_QOS, WAVELENGTHS_QOS

pytestmark = pytest.mark.ros


class Feeder(Node):
    """Publishes spectra + mocap at 500 Hz from a timer and keeps the recorder's diagnostics."""

    def __init__(self, ctx):
        super().__init__('crash_feeder', context=ctx, use_global_arguments=False)
        from geometry_msgs.msg import PoseArray
        from std_msgs.msg import Float32MultiArray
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
        return self.pub.get_subscription_count() and self.pub_mocap.get_subscription_count()


def _recover(out):
    assert cli(['bag', 'repair', str(out)]) == 0
    stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(out, [TOPIC_SPECTRA])]
    total = sum(1 for _ in read_messages(out))
    return stamps, total


def test_kill_9_then_repair_recovers_everything_acknowledged(tmp_path, capsys):
    out = tmp_path / 'killed'
    with ros_context() as ctx:
        feeder = Feeder(ctx)
        ex = make_executor(ctx, feeder)
        proc = start('recorder', f'output:={out}', 'flush_period:=0.2',
                     'diagnostics_period:=0.3')
        try:
            wait_for(lambda: feeder.connected() or proc.poll() is not None,
                     what='recorder subscriptions', executor=ex)
            feeder.running = True
            wait_for(lambda: int(feeder.diag.get('flushed', 0)) >= 400
                     or proc.poll() is not None, what='400 flushed messages', executor=ex)
            acked, sent = int(feeder.diag['flushed']), feeder.sent
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        feeder.destroy_node()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / 'metadata.yaml').exists()
    assert cli(['bag', 'info', str(out)]) == 1
    assert 'edgefbg bag repair' in capsys.readouterr().err
    stamps, total = _recover(out)
    print(f'acknowledged {acked}, recovered {total} messages ({len(stamps)} spectra), '
          f'published {sent} spectra before the kill')
    assert acked <= total
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]
    assert len(stamps) <= sent
    assert (out / 'damaged' / 'killed_0.mcap').exists()
    assert_honours_contract('bag', out)


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))


def test_full_disk_mid_recording_stops_with_a_clear_error_and_keeps_the_data(tmp_path):
    out = tmp_path / 'full'
    with ros_context() as ctx:
        feeder = Feeder(ctx)
        ex = make_executor(ctx, feeder)
        proc = start('recorder', f'output:={out}', 'compression:=none',
                     'diagnostics_period:=0.2', preexec_fn=_limit_file_size)
        try:
            wait_for(lambda: feeder.connected() or proc.poll() is not None,
                     what='recorder subscriptions', executor=ex)
            feeder.running = True
            wait_for(lambda: proc.poll() is not None, what='recorder to stop', executor=ex)
            acked = int(feeder.diag.get('flushed', 0))
            rc, err = stop(proc, sig=None)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        feeder.destroy_node()
    print(err.splitlines()[-1])
    assert rc == 1, err
    assert 'recorder: error:' in err and 'File too large' in err and 'Traceback' not in err
    assert 'edgefbg bag repair' in err
    stamps, total = _recover(out)
    assert 0 < acked <= total
    assert len(stamps) > 100
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]


def test_low_disk_space_closes_the_bag_before_it_is_full(tmp_path):
    out = tmp_path / 'low'
    proc = start('recorder', f'output:={out}', 'min_free_mb:=1e12', 'diagnostics_period:=0.1')
    rc, err = stop(proc, sig=None)
    assert rc == 1 and 'disk almost full' in err and 'min_free_mb' in err, err
    assert 'Traceback' not in err
    assert (out / 'metadata.yaml').exists()
    assert cli(['bag', 'info', str(out)]) == 0


@pytest.mark.parametrize('case', ['parent_is_a_file', 'not_empty', 'read_only'])
def test_unwritable_output_is_a_clear_error(tmp_path, case):
    if case == 'parent_is_a_file':
        (tmp_path / 'file').write_text('x')
        out = tmp_path / 'file' / 'bag'
    elif case == 'not_empty':
        out = tmp_path / 'used'
        out.mkdir()
        (out / 'keep.txt').write_text('x')
    else:
        if os.geteuid() == 0:
            pytest.skip('root writes into read-only directories')
        ro = tmp_path / 'ro'
        ro.mkdir()
        ro.chmod(0o500)
        out = ro / 'bag'
    proc = start('recorder', f'output:={out}')
    rc, err = stop(proc, sig=None)
    assert rc == 1, err
    assert 'recorder: error:' in err and str(out) in err and 'Traceback' not in err


def test_bad_parameter_is_named(tmp_path):
    proc = start('recorder', f'output:={tmp_path / "x"}', 'compression:=gzip')
    rc, err = stop(proc, sig=None)
    assert rc == 1 and 'compression' in err and 'Traceback' not in err, err
