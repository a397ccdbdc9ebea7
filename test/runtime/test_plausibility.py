"""The plausibility gate on model outputs (docs/design.md §4): synthetic shapes that break each
rule, twin shapes that keep them, the limits a model file states, and the sink refusing what
fails (counted per reason, WARN on /diagnostics)."""

import json
import math

import numpy as np
import pytest

from edgefbg_ros.errors import ModelContractError
from edgefbg_ros.runtime.gate import IMPLAUSIBLE_KEYS
from edgefbg_ros.runtime.plausibility import (
    METADATA_KEY,
    REASONS,
    ShapeLimits,
    fit_shape_limits,
    reason_counts,
    segment_distances,
)
from edgefbg_ros.runtime.sink import ShapeSink
from edgefbg_ros.sim import simulate_dataset

S = 0.015
"""Marker arc spacing of the contract (30 cm, 21 markers)."""


def along(turn, lift=None):
    """Markers 15 mm apart along a curve whose tangent turns by ``turn[i]`` (rad) at marker i+1.

    In the xy plane (``lift``: a z offset per marker, m).
    """
    heading = np.concatenate([[0.0], np.cumsum(turn)])
    steps = S * np.stack([np.cos(heading), np.sin(heading), np.zeros(20)], -1)
    pts = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    if lift is not None:
        pts[:, 2] += lift
    return pts


def straight():
    return along(np.zeros(19))


def helix(radius, pitch):
    """Markers 15 mm apart along a helix about z through the origin."""
    c = pitch / (2 * math.pi)
    phi = np.arange(21) * S / math.hypot(radius, c)
    return np.stack([radius * np.sin(phi), radius * (1 - np.cos(phi)), c * phi], -1)


def synthetic():
    """One shape per way of failing, and the reason the check must give first."""
    nan = straight()
    nan[7, 1] = np.nan
    kink = np.zeros(19)
    kink[9] = math.pi / 2                                      # 105 1/m over one spacing
    coil = straight()
    phi = np.arange(18) * 1.3                                  # a 3 mm coil at the base
    coil[3:] = coil[2] + 3e-3 * np.stack([np.sin(phi), 1 - np.cos(phi), 0.2 * phi], -1)
    loop_r = 0.25 / (2 * math.pi)                              # 25 cm around: overlaps itself
    loop = along(np.full(19, S / loop_r), lift=np.linspace(0, 5e-4, 21))
    return [(nan, 'nonfinite'), (straight() * 1.5, 'spacing'), (along(kink), 'curvature'),
            (coil, 'spacing'), (loop, 'self_intersection'), (helix(0.02, 0.012), 'coil')]


def test_a_shape_failing_each_way_gets_its_reason():
    shapes, want = zip(*synthetic())
    limits = ShapeLimits()
    codes = limits.check(np.stack([straight(), *shapes]))
    assert [REASONS[c - 1] if c else None for c in codes] == [None, *want]
    masks = limits.violations(np.stack(shapes))
    coil = want.index('spacing', 2)
    assert masks['curvature'][coil] and masks['coil'][coil]    # the base coil breaks them all
    assert not masks['spacing'][want.index('self_intersection')]
    assert reason_counts(codes) == {'nonfinite': 1, 'spacing': 2, 'curvature': 1,
                                    'self_intersection': 1, 'coil': 1}


def test_each_rule_sits_at_its_limit():
    limits = ShapeLimits()
    lo, hi = limits.chord_range_m
    assert hi == pytest.approx(S * 1.3) and lo == pytest.approx(
        2 / 100 * math.sin(100 * S / 2) * 0.7)
    for scale, ok in ((1.29 / 1.0, True), (1.31, False)):
        assert (limits.check(straight()[None] * scale)[0] == 0) == ok
    for angle, ok in ((0.99 * 100 * S, True), (1.01 * 100 * S, False)):
        turn = np.zeros(19)
        turn[5] = angle
        assert (limits.check(along(turn)[None])[0] == 0) == ok
    spread = np.full(19, 3 * math.pi / 19)                      # gentle, but 1.5 turns in all
    rise = np.linspace(0, 0.03, 21)                             # 2 cm between the turns
    assert limits.check(along(0.95 * spread, lift=rise)[None])[0] == 0
    assert REASONS[limits.check(along(1.05 * spread, lift=rise)[None])[0] - 1] == 'coil'


def test_segment_distance_is_exact():
    a0, da = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]])
    cases = [((0.5, -1, 0.3), (0, 2, 0), 0.3), ((2, 0, 0), (1, 0, 0), 1.0),
             ((-1, 1, 0), (0, 1, 0), math.sqrt(2)), ((3, 4, 0), (1, 0, 0), math.sqrt(20))]
    for b0, db, want in cases:
        got = segment_distances(a0, da, np.array([b0], float), np.array([db], float))
        assert got[0] == pytest.approx(want)


@pytest.fixture(scope='module')
def twin_shapes():
    """Twin shapes with mocap noise: vigorous ones (the smooth prior bent harder, up to its
    bound) and the default realistic prior's; and each shape's sharpest noise-free bend (1/m)."""
    sets = [simulate_dataset('smooth', sessions=6, seconds=1.0, seed=3, mocap__dropout=0.0,
                             shape__curvature_rms=12.0, shape__session_scale_sd=0.6),
            simulate_dataset('paper', sessions=2, seconds=1.0, seed=4, mocap__dropout=0.0)]
    points = np.concatenate([d['points'] for d in sets])
    truth = np.concatenate([d['truth_points'] for d in sets]).astype(np.float64)
    u = np.diff(truth, axis=1)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    bend = np.arccos(np.clip((u[:, 1:] * u[:, :-1]).sum(-1), -1, 1)).max(axis=1) / S
    return points, bend


def test_twin_shapes_pass_the_default_and_the_fitted_limits(twin_shapes):
    points, bend = twin_shapes
    assert (bend > 40).sum() > 50                               # the prior's sharpest bends
    assert not ShapeLimits().check(points).any()
    fitted = fit_shape_limits(points)
    assert fitted.source == 'fitted'
    assert fitted.spacing_m == pytest.approx(S, rel=0.02)
    assert 40 < fitted.max_curvature < ShapeLimits().max_curvature
    assert not fitted.check(points).any()
    shapes, want = zip(*synthetic())
    assert all(fitted.check(np.stack(shapes)))


def test_limits_round_trip_through_metadata_and_refuse_nonsense():
    limits = ShapeLimits(spacing_m=0.016, max_curvature=70.0)
    text = limits.to_json(margin=1.5, shapes=100)
    assert json.loads(text)['shapes'] == 100
    back = ShapeLimits.from_metadata({METADATA_KEY: text})
    assert back.source == 'model file' and back.replace(source='defaults') == limits
    assert ShapeLimits.from_metadata({}) == ShapeLimits()
    for bad, what in (('{', 'not JSON'), ('[1]', 'JSON object'),
                      ('{"spacing_m": 0.015}', 'lacks spacing_tolerance'),
                      (text.replace('70', '-70'), 'max_curvature must be a positive')):
        with pytest.raises(ModelContractError, match=what):
            ShapeLimits.from_metadata({METADATA_KEY: bad})


def test_the_sink_publishes_no_implausible_shape_and_counts_it_by_reason():
    refused, nonfinite, published = [], [], []
    sink = ShapeSink(lambda p, q, s: (p, s), lambda a, b: published.append(b), lambda: 0,
                     nonfinite.append, limits=ShapeLimits(),
                     on_implausible=lambda reason, n: refused.append((reason, n)))
    shapes, _ = zip(*synthetic()[1:])
    pts = np.stack([straight(), *shapes, straight()]).astype(np.float32)
    n = len(pts)
    sink(pts, np.arange(n), np.ones(n, bool), np.zeros(n))
    assert published == [0, n - 1] and sink.published == 2 and not nonfinite
    assert sorted(refused) == [('coil', 1), ('curvature', 1), ('self_intersection', 1),
                               ('spacing', 2)]
    assert {f'implausible_{r}' for r, _ in refused} <= set(IMPLAUSIBLE_KEYS)
    sink.set_limits(None)
    sink(pts, np.arange(n), np.ones(n, bool), np.zeros(n))
    assert sink.published == 2 + n


def test_implausible_outputs_are_rejected_counted_and_warn(monkeypatch):
    from test_runtime_health import Parts, identity

    parts = Parts()
    parts.sink.set_limits(ShapeLimits())
    parts.sink.on_implausible = lambda r, n: parts.gate.refuse_implausible(r, n)
    coil = synthetic()[3][0].astype(np.float32)
    good = parts.model.predict
    monkeypatch.setattr(parts.runner, 'predict', lambda x: np.repeat(coil[None], len(x), 0))
    parts.send()
    values = parts.health.values()
    assert values['implausible'] == values['implausible_spacing'] == 1
    assert values['rejected'] == 1 and values['published'] == 0 and not parts.shapes
    assert values['shape_limits'] == 'defaults'
    assert identity(parts.health.counts()) and parts.health.counts().idle
    level, text = parts.health.level(values, 0.0)
    assert level == 'warn' and text.startswith('1 shapes the fiber cannot take were not '
                                               'published in the last 5 s (spacing 1)')
    monkeypatch.setattr(parts.runner, 'predict', good)
    parts.send()
    assert parts.health.level(parts.health.values(), 100.0)[0] == 'ok'
