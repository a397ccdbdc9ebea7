"""The shape sink without ROS: what it hands the encoder and the publisher, and what it counts."""

import numpy as np
import pytest

from edgefbg_ros.runtime.poses import tangent_quaternions
from edgefbg_ros.runtime.sink import ShapeSink
from edgefbg_ros.runtime.smoothing import SmoothingConfig

T0 = 1_700_000_000_000_000_000


class Out:
    """Encoder, publisher and clocks for a sink; records what was published."""

    def __init__(self):
        self.encoded, self.published, self.nonfinite = [], [], []
        self.now = T0 + 2_000_000

    def encode(self, points, quats, stamp):
        self.encoded.append((points.copy(), quats.copy(), int(stamp)))
        return b'shape%d' % len(self.encoded), b'path%d' % len(self.encoded)

    def sink(self, **kw):
        return ShapeSink(self.encode, lambda a, b: self.published.append((a, b)),
                         lambda: self.now, self.nonfinite.append, clock=lambda: 10.0, **kw)


def bent(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 0.3, 21)
    pts = np.stack([s, 0.1 * s ** 2, np.zeros_like(s)], -1)
    return (pts + rng.normal(0, 1e-3, (n, 21, 3))).astype(np.float32)


def test_finite_shapes_are_oriented_encoded_and_published_in_order():
    out = Out()
    sink = out.sink()
    pts = bent(3)
    stamps = np.array([T0, T0 + 10, T0 + 20], np.int64)
    valid = np.array([True, False, True])
    sink(pts, stamps, valid, np.array([9.5, 9.6, 9.7]))
    assert out.nonfinite == [1]
    assert [e[2] for e in out.encoded] == [T0, T0 + 20]
    for (p, q, _), want in zip(out.encoded, pts[valid]):
        np.testing.assert_allclose(p, want, atol=1e-7)
        np.testing.assert_allclose(q, tangent_quaternions(want), atol=1e-7)
    assert out.published == [(b'shape1', b'path1'), (b'shape2', b'path2')]
    assert sink.published == 2 and sink.output_rate.total == 2
    assert sorted(sink.latency.values()) == pytest.approx([1.99998e-3, 2e-3])
    assert sorted(sink.processing.values()) == pytest.approx([0.3, 0.5])


def test_nothing_is_published_when_no_prediction_is_finite():
    out = Out()
    sink = out.sink()
    sink(bent(2), np.array([T0, T0 + 1]), np.array([False, False]), np.zeros(2))
    assert out.nonfinite == [2] and not out.published and sink.published == 0


def test_smoothing_blends_consecutive_shapes():
    out = Out()
    sink = out.sink(smoothing=SmoothingConfig(tau_ms=20.0))
    a, b = bent(1, 1), bent(1, 2)
    sink(a, np.array([T0]), np.array([True]), np.zeros(1))
    sink(b, np.array([T0 + 10_000_000]), np.array([True]), np.zeros(1))
    w = 1 - np.exp(-10 / 20)
    np.testing.assert_allclose(out.encoded[1][0], a[0] + w * (b[0] - a[0]), atol=1e-6)
    assert sink.smoother.restarts == 0


def test_shape_by_shape_publishing_checks_the_call_once():
    """Under a budget with ``late='drop'`` the runner publishes shape by shape; the limits are
    checked once for the whole call (a lone shape's check costs nearly a batch's), and an
    implausible shape among them is still refused and counted by its reason."""
    from edgefbg_ros.runtime.batching import BatchConfig, BatchRunner
    from edgefbg_ros.runtime.plausibility import ShapeLimits

    out, refused, checked = Out(), [], []

    class Counting(ShapeLimits):
        def check(self, points):
            checked.append(len(points))
            return super().check(points)

    sink = out.sink(limits=Counting(),
                    on_implausible=lambda reason, n: refused.append((reason, n)))
    shapes = bent(8)
    shapes[5, 10:] = shapes[5, 10]                  # markers 11-21 on one point: spacing
    runner = BatchRunner(lambda x: shapes[:len(x)], sink,
                         BatchConfig(budget_s=30.0, late='drop', max_batch=8))
    for k in range(8):
        runner.submit(np.zeros((3, 125), np.float32), T0 + k)
    while runner.pending:
        runner.step()
    assert checked == [8] and refused == [('spacing', 1)]
    assert [e[2] for e in out.encoded] == [T0 + k for k in range(8) if k != 5]
    assert runner.processed == 8 and runner.dropped == 0
