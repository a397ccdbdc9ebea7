"""The inference node's /diagnostics rules without ROS: a gate, a runner and a sink wired as
the node wires them, a stand-in model and parameters."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from edgefbg_ros.runtime.batching import BatchConfig, BatchRunner
from edgefbg_ros.runtime.frames import FrameLimits
from edgefbg_ros.runtime.gate import REJECT_REASONS, Admitted, FrameGate
from edgefbg_ros.runtime.health import DIAGNOSTICS_WINDOW_PERIODS, InferHealth, RecentCounts
from edgefbg_ros.runtime.sink import ShapeSink

T0 = 1_700_000_000_000_000_000
PERIOD = 10_000_000
KEYS = [
    'input_rate_hz', 'output_rate_hz', 'latency_p50_ms', 'latency_p99_ms', 'processing_p50_ms',
    'processing_p99_ms', 'model_call_p50_ms', 'model_call_p99_ms', 'received',
    'spectra_publishers', 'lost_in_transport', 'published', 'rejected', 'dropped',
    'dropped_budget', 'budget_misses', 'dropped_late', 'latency_budget_ms',
    'latency_headroom_ms', 'frame_period_ms', 'stamp_resets', 'stream_pauses', 'smoothing_ms',
    'smoothing_restarts', 'input_noise_fano', 'trained_noise_fano', 'noise_ratio',
    'shape_limits', 'implausible', 'implausible_spacing', 'implausible_curvature',
    'implausible_self_intersection', 'implausible_coil', 'input_score_p50', 'input_score_p99',
    'input_score_high_fraction', 'input_score_threshold', 'input_scored', 'input_score_high',
    'tip_sigma_p50_m', 'tip_sigma_p99_m', 'tip_sigma_high_fraction', 'tip_sigma_warn_m',
    'tip_sigmas', 'tip_sigma_high', 'pending',
    'model_calls', 'mean_batch', 'model_errors', 'model_failed', 'overload_policy', 'model_id',
    'state', 'state_resets', 'trained_on', 'calibration_recovered', 'providers', 'wavelengths',
    *(f'rejected_{r}' for r in (
        'encoding', 'height', 'width', 'step', 'data_size', 'nonfinite', 'negative',
        'saturated', 'low_signal', 'zero_stamp', 'duplicate_stamp', 'stamp_backwards',
        'wavelength_mismatch', 'nonfinite_output')),
]
"""Every /diagnostics key of the inference node, in its order (docs/design.md §3)."""


def image(x, stamp_ns):
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           encoding='32FC1', height=3, width=125, step=500, is_bigendian=0,
                           data=np.asarray(x, '<f4').tobytes())


def good(seed=0):
    x = np.linspace(0, 1, 125)
    peaks = sum(20000 * np.exp(-((x - c) / 0.05) ** 2) for c in (0.3, 0.5, 0.7))
    rng = np.random.default_rng(seed)
    return (1000 + peaks + rng.normal(0, 30, (3, 125))).astype(np.float32)


class Model:
    """What the node and its health read of a ShapeModel; ``fail`` makes calls raise."""

    model_id = 'stand-in'
    metadata = {'trained_on': 'twin'}
    providers = ['CPUExecutionProvider']

    def __init__(self):
        self.fail = False
        self.nonfinite = False
        self.sigma = None
        """A sigma (m) of every point: predictions come packed with it (points_sigma)."""

    def predict(self, x):
        if self.fail:
            raise RuntimeError('boom')
        y = np.zeros((len(x), 21, 3), np.float32)
        y[:, :, 0] = np.linspace(0, 0.3, 21)
        if self.nonfinite:
            y[0, 3, 1] = np.nan
        if self.sigma is not None:
            y = np.concatenate([y, np.full((len(x), 21, 1), self.sigma, np.float32)], axis=-1)
        return y

    @staticmethod
    def check_wavelengths(wavelengths):
        return None if len(wavelengths) == 125 else f'{len(wavelengths)} bins, expected 125'


class Parts:
    """Gate -> runner -> sink -> health, as the inference node wires them (no worker thread)."""

    def __init__(self, noise_reference=None, **config):
        self.model = Model()
        self.config = SimpleNamespace(**{
            'latency_budget_ms': 0.0, 'latency_headroom_ms': 0.0, 'smoothing_ms': 0.0,
            'overload_policy': 'batch', 'noise_warn_ratio': 1.5, 'diagnostics_period': 1.0,
            **config})
        self.gate = FrameGate(FrameLimits(), self.model.check_wavelengths, noise_reference)
        self.shapes = []
        self.errors = []
        self.tips = []
        self.sink = ShapeSink(lambda p, q, s: (p.copy(), s), lambda a, b: self.shapes.append(b),
                              lambda: T0, self.gate.refuse_output,
                              publish_tip=lambda *tip: self.tips.append(tip),
                              tip_sigma_warn=0.02)
        self.runner = BatchRunner(self.model.predict, self.sink, BatchConfig(),
                                  on_error=self.errors.append)
        self.health = InferHealth(self.gate, self.runner, self.sink, self.model, self.config,
                                  lambda: 1)
        self.stamp = T0

    def send(self, x=None, run=True):
        self.stamp += PERIOD
        got = self.gate.admit(image(good() if x is None else x, self.stamp), self.stamp)
        if isinstance(got, Admitted):
            self.runner.submit(got.spectra, got.stamp_ns, None, got.age_s)
            if run:
                self.runner.step()
        return got


def identity(c):
    return c.received == c.published + c.rejected + c.dropped + c.model_failed + c.pending


def test_values_keep_every_key_in_order_and_the_accounting_adds_up():
    parts = Parts()
    for _ in range(3):
        parts.send()
    bad = good()
    bad[0, 0] = np.nan
    parts.send(bad)
    parts.send(run=False)
    values = parts.health.values()
    assert list(values) == KEYS
    assert [k for k in values if k.startswith('rejected_')] == \
        [f'rejected_{r}' for r in REJECT_REASONS]
    assert values['received'] == 5 and values['published'] == 3 and values['pending'] == 1
    assert values['rejected'] == values['rejected_nonfinite'] == 1
    assert values['spectra_publishers'] == 1 and values['model_calls'] == 3
    assert values['mean_batch'] == 1.0 and values['wavelengths'] == 'not received'
    assert (values['model_id'], values['trained_on'], values['providers']) == \
        ('stand-in', 'twin', 'CPUExecutionProvider')
    assert (values['state'], values['state_resets']) == ('none', 0)     # no recurrent state
    assert values['overload_policy'] == 'batch' and values['latency_budget_ms'] == 0.0
    assert math.isnan(values['trained_noise_fano']) and math.isnan(values['noise_ratio'])
    counts = parts.health.counts()
    assert identity(counts) and not counts.idle
    parts.runner.step()
    counts = parts.health.counts()
    assert identity(counts) and counts.idle and counts.published == 4 == len(parts.shapes)


def test_nonfinite_predictions_count_as_rejected_and_keep_the_accounting():
    parts = Parts()
    parts.model.nonfinite = True
    parts.send()
    counts = parts.health.counts()
    assert parts.gate.rejected == {'nonfinite_output': 1} and counts.published == 0
    assert identity(counts) and counts.idle
    assert parts.health.values()['rejected_nonfinite_output'] == 1


def test_ok_warn_and_back_to_ok_over_the_window():
    parts = Parts()
    window = DIAGNOSTICS_WINDOW_PERIODS * parts.config.diagnostics_period
    assert parts.health.level(parts.health.values(), 0.0) == ('ok', '0 Hz')
    parts.send(np.full((3, 125), 40.0, np.float32))           # low_signal
    values = parts.health.values()
    assert parts.health.level(values, 1.0) == (
        'warn', f'1 rejected, 0 dropped, 0 over budget, 0 lost in transport in the last '
                f'{window:g} s')
    parts.send()
    assert parts.health.level(parts.health.values(), 1.0 + window - 0.5)[0] == 'warn'
    level, text = parts.health.level(parts.health.values(), 2.0 + window)
    assert level == 'ok' and text.endswith(' Hz')


def test_a_wavelength_mismatch_is_an_error_until_it_matches():
    parts = Parts()
    assert parts.gate.set_wavelengths(np.zeros(100)) == '100 bins, expected 125'
    assert parts.health.level(parts.health.values(), 0.0) == ('error', '100 bins, expected 125')
    assert parts.health.values()['wavelengths'] == 'mismatch'
    assert parts.gate.set_wavelengths(np.zeros(125)) is None
    values = parts.health.values()
    assert values['wavelengths'] == 'ok'
    assert parts.health.level(values, 0.0)[0] == 'ok'


def test_failed_model_calls_are_an_error_in_the_window():
    parts = Parts()
    parts.model.fail = True
    parts.send()
    values = parts.health.values()
    assert values['model_errors'] == 1 and values['model_failed'] == 1
    assert parts.errors and 'RuntimeError: boom' in parts.errors[0]
    assert parts.health.level(values, 0.0) == (
        'error', '1 model calls failed recently: RuntimeError: boom')
    assert identity(parts.health.counts()) and parts.health.counts().idle
    parts.model.fail = False
    parts.send()
    assert parts.health.level(parts.health.values(), 100.0)[0] == 'ok'


def test_noise_above_the_ratio_warns_unless_the_check_is_off():
    parts = Parts(noise_reference=0.5)
    values = {**parts.health.values(), 'noise_ratio': 2.0, 'input_noise_fano': 2.0,
              'trained_noise_fano': 0.5}
    level, text = parts.health.level(values, 0.0)
    assert level == 'warn' and text.startswith("read-out noise 2.00x that of the model's")
    assert '(Fano factor 2 against 0.5 counts)' in text
    assert parts.health.level({**values, 'noise_ratio': 1.4}, 0.0)[0] == 'ok'
    assert Parts(noise_warn_ratio=0.0).health.level(values, 0.0)[0] == 'ok'


def test_noise_ratio_comes_from_the_admitted_frames():
    parts = Parts(noise_reference=1.0)
    for k in range(30):
        parts.send(good(k))
    values = parts.health.values()
    assert values['trained_noise_fano'] == 1.0
    assert values['noise_ratio'] == pytest.approx(math.sqrt(values['input_noise_fano']))


def test_recent_counts_report_growth_within_the_window():
    recent = RecentCounts(5.0)
    assert recent.update(0.0, {'a': 2}) == {'a': 2}             # from the start
    assert recent.update(3.0, {'a': 3}) == {'a': 3}
    assert recent.update(5.0, {'a': 3}) == {'a': 1}             # since t=0
    assert recent.update(9.0, {'a': 3}) == {'a': 0}             # since t=3


def test_serving_a_calibration_that_did_not_recover_its_day_warns():
    """A file whose ``edgefbg.calibrated_on`` says ``recovered: false`` keeps serving shapes,
    with WARN and the reason; ``true`` and a file that states nothing are OK."""
    parts = Parts()
    parts.send()
    cal = {'holdout_tip_median_mm': {'before': 276.7, 'after': 277.1},
           'known_day_tip_median_mm': 44.2, 'recovered': False}
    for metadata, recovered in (({**Model.metadata, 'calibrated_on': json.dumps(cal)}, 'no'),
                                ({**Model.metadata, 'calibrated_on': '{not json'}, 'n/a')):
        parts.model.metadata = metadata
        values = parts.health.values()
        assert values['calibration_recovered'] == recovered
        level, text = parts.health.level(values, 1.0)
        if recovered == 'no':
            assert level == 'warn' and '277.1 mm against its known-day 44.2 mm' in text
        else:
            assert level == 'ok'
    assert len(parts.shapes) == 1
    parts.model.metadata = {**Model.metadata, 'calibrated_on': json.dumps(
        {**cal, 'recovered': True})}
    assert parts.health.values()['calibration_recovered'] == 'yes'
    assert parts.health.level(parts.health.values(), 2.0)[0] == 'ok'


def test_a_model_with_sigma_publishes_the_tip_and_warns_while_it_is_uncertain():
    """Packed predictions (points, then a sigma per point): every published shape also gives
    its tip's pose with the variance sigma² on each axis (``/fbg/tip``); while more than half
    of the window's shapes have a tip sigma above ``tip_sigma_warn`` the level is WARN and the
    shapes are still published; a non-finite sigma is a non-finite prediction."""
    parts = Parts()
    window = DIAGNOSTICS_WINDOW_PERIODS * parts.config.diagnostics_period
    parts.model.sigma = 0.01
    parts.send()
    assert len(parts.shapes) == len(parts.tips) == 1
    position, quat, variance, stamp = parts.tips[0]
    np.testing.assert_allclose(position, [0.3, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(variance, [1e-4] * 3, rtol=1e-5)
    assert stamp == parts.stamp and np.isclose(np.linalg.norm(quat), 1.0)
    values = parts.health.values()
    assert values['tip_sigmas'] == 1 and values['tip_sigma_high'] == 0
    assert values['tip_sigma_p50_m'] == pytest.approx(0.01)
    assert parts.health.level(values, 1.0)[0] == 'ok'
    parts.model.sigma = 0.05
    parts.send()
    parts.send()
    level, text = parts.health.level(parts.health.values(), 2.0)
    assert level == 'warn' and text.startswith('uncertain shapes: the tip sigma of 2 of 3 shapes')
    assert len(parts.shapes) == 3
    parts.model.sigma = 0.01
    for _ in range(3):
        parts.send()
    assert parts.health.level(parts.health.values(), 3.0 + window)[0] == 'ok'
    parts.model.sigma = np.nan
    parts.send()
    assert parts.gate.rejected == {'nonfinite_output': 1} and len(parts.tips) == 6
