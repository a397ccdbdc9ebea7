"""Shapes the fiber cannot take: the plausibility gate on every model output (docs/design.md §4).

A learned model maps any input to some 21 points, including inputs unlike its training (a new
lab day), and then it can return a shape no fiber can take: a coil of a few millimetres at the
base, a kink, a fiber stretched or shrunk, a loop through itself. Such a shape must not steer
an instrument. :class:`ShapeLimits` states what a shape of this fiber can be and
:meth:`ShapeLimits.check` gives each shape of a batch the first rule it breaks
(:data:`REASONS`):

- ``nonfinite``: a coordinate is NaN or inf;
- ``spacing``: the chord between adjacent markers is longer than their arc spacing plus the
  tolerance, or shorter than the chord of that arc bent at the curvature limit, less the
  tolerance (markers sit at fixed arc positions along the fiber, docs/design.md §1);
- ``curvature``: the turning angle between consecutive chords over the arc spacing (the
  discrete curvature) exceeds the limit;
- ``self_intersection``: two non-adjacent chords come closer than the clearance (the fiber
  cannot pass through itself);
- ``coil``: the turning angles sum to more than the limit (the fiber winds around).

The limits come from the model file (``edgefbg.shape_limits``, written at export from the
training shapes by :func:`fit_shape_limits`: each statistic's 99.99th percentile times a
stated margin) or, for a file without that key, from conservative physical defaults
(:class:`ShapeLimits`' field defaults). The inference node refuses a shape that fails
(counted per reason on ``/diagnostics``, docs/design.md §3); ``edgefbg evaluate`` and
``edgefbg calibrate`` count their predictions with the same function.

Vectorised over shapes; the clearance test computes exact chord-to-chord distances only for
the pairs whose midpoints are close enough to matter. numpy only (runtime, docs/design.md §7).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.contract import POINTS
from edgefbg_ros.errors import ModelContractError

METADATA_KEY = 'shape_limits'
"""``edgefbg.`` metadata key (without the prefix) of the limits, a JSON object."""
REASONS = ('nonfinite', 'spacing', 'curvature', 'self_intersection', 'coil')
"""Why a shape is implausible, in the order they are checked; code ``k + 1`` is ``REASONS[k]``
and code 0 a plausible shape."""
FIBER_LENGTH_M = 0.30
"""The sensing length the contract's markers span (docs/design.md §1: 30 cm, 21 points)."""
FIT_PERCENTILE = 99.99
"""Percentile of the training shapes' statistics that :func:`fit_shape_limits` scales."""
DEFAULT_MARGIN = 1.5
"""Factor on that percentile: a model's outputs scatter more than its training labels."""
MIN_TOLERANCE = 0.1
"""Smallest spacing tolerance :func:`fit_shape_limits` writes (prediction errors)."""
_FIELDS = ('spacing_m', 'spacing_tolerance', 'max_curvature', 'min_clearance_m',
           'max_turning_rad')


@dataclass(frozen=True)
class ShapeLimits:
    """What a shape of this fiber can be (module docstring); defaults for a file without them.

    The defaults are physical, not statistical: 30 cm over 20 spacings; chords within 30 % of
    it (the tolerance of the markers' ordering, docs/design.md §5); a bend radius of at least
    1 cm, well beyond what the twin and the real recordings reach (docs/physics.md §0); 1 mm
    between non-adjacent chords (the fiber's own tube); one and a half turns in all.
    """

    spacing_m: float = FIBER_LENGTH_M / (POINTS - 1)
    """Arc length between adjacent markers (m)."""
    spacing_tolerance: float = 0.3
    """Allowed relative error of a chord, beyond the range its arc allows."""
    max_curvature: float = 100.0
    """Discrete curvature limit (1/m)."""
    min_clearance_m: float = 1e-3
    """Smallest distance between non-adjacent chords (m)."""
    max_turning_rad: float = 3 * math.pi
    """Largest sum of the turning angles along the fiber (rad)."""
    source: str = 'defaults'
    """Where they came from: ``defaults`` or ``model file`` (not stored)."""

    def __post_init__(self) -> None:
        for name in _FIELDS:
            value = getattr(self, name)
            try:
                ok = not isinstance(value, (bool, str)) and math.isfinite(value) and value > 0
            except TypeError:
                ok = False
            if not ok:
                raise ModelContractError(f'shape limits: {name} must be a positive number, '
                                         f'got {value!r} (docs/design.md §4)')
            object.__setattr__(self, name, float(value))

    @property
    def chord_range_m(self) -> tuple[float, float]:
        """Shortest and longest chord between adjacent markers that pass (m)."""
        half = 0.5 * self.max_curvature * self.spacing_m
        bent = self.spacing_m * math.sin(half) / half if half < math.pi else 0.0
        return bent * (1 - self.spacing_tolerance), self.spacing_m * (1 + self.spacing_tolerance)

    def violations(self, points) -> dict[str, np.ndarray]:
        """Each reason's boolean mask ``[N]`` over the shapes ``points`` ``[N, M, 3]`` (m).

        A shape that is not finite breaks only ``nonfinite``: the geometry of the others is
        not computed for it.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 3 or p.shape[-1] != 3 or p.shape[1] < 3:
            raise ValueError(f'shapes must be [N, M >= 3, 3] positions, got {p.shape}')
        finite = np.isfinite(p).all(axis=(1, 2))
        whole = finite.all()
        if not whole:
            p = np.where(finite[:, None, None], p, 0.0)
        d = p[:, 1:] - p[:, :-1]
        chord = np.sqrt(np.einsum('nmk,nmk->nm', d, d))
        lo, hi = self.chord_range_m
        shortest = chord.min(axis=1)
        spacing = (shortest < lo) | (chord.max(axis=1) > hi)
        angle = _turning_angles(d / np.maximum(chord, 1e-12)[..., None])
        curvature = angle.max(axis=1) > self.max_curvature * self.spacing_m
        turning = angle.sum(axis=1)
        coil = turning > self.max_turning_rad
        crossing = np.zeros(len(p), bool)
        maybe = turning > _safe_turning(shortest, self.min_clearance_m)
        if maybe.any():
            crossing[maybe] = _too_close(p[maybe], d[maybe], chord[maybe], self.min_clearance_m)
        masks = {'spacing': spacing, 'curvature': curvature, 'self_intersection': crossing,
                 'coil': coil}
        if not whole:
            masks = {k: v & finite for k, v in masks.items()}
        return {'nonfinite': ~finite, **masks}

    def check(self, points) -> np.ndarray:
        """The first reason each shape of ``points`` ``[N, M, 3]`` breaks: int8 codes ``[N]``.

        0 for a plausible shape, ``k + 1`` for ``REASONS[k]`` (:func:`reason_counts`).
        """
        masks = self.violations(points)
        codes = np.zeros(len(masks['nonfinite']), np.int8)
        for k in range(len(REASONS) - 1, -1, -1):
            codes[masks[REASONS[k]]] = k + 1
        return codes

    def to_json(self, **provenance) -> str:
        """The ``edgefbg.shape_limits`` value: the limits and how they were found."""
        body = {name: float(getattr(self, name)) for name in _FIELDS}
        return json.dumps({**body, **provenance}, separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> ShapeLimits:
        """Read an ``edgefbg.shape_limits`` value; ModelContractError naming what is wrong."""
        try:
            value = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ModelContractError(f'edgefbg.{METADATA_KEY} is not JSON: {exc} '
                                     '(docs/design.md §4)') from None
        if not isinstance(value, dict):
            raise ModelContractError(f'edgefbg.{METADATA_KEY} must be a JSON object '
                                     '(docs/design.md §4)')
        missing = [name for name in _FIELDS if name not in value]
        if missing:
            raise ModelContractError(f'edgefbg.{METADATA_KEY} lacks {", ".join(missing)} '
                                     '(docs/design.md §4)')
        return cls(**{name: value[name] for name in _FIELDS}, source='model file')

    @classmethod
    def from_metadata(cls, metadata: dict[str, str]) -> ShapeLimits:
        """The limits a model file states (metadata without the key prefix), else defaults."""
        text = metadata.get(METADATA_KEY)
        return cls() if text is None else cls.from_json(text)

    def replace(self, **changes) -> ShapeLimits:
        """These limits with some fields changed (e.g. the node's ``max_curvature``)."""
        return dataclasses.replace(self, **changes)


def _turning_angles(u: np.ndarray) -> np.ndarray:
    """Angles (rad) between consecutive unit chords ``u`` ``[N, M, 3]``: ``[N, M - 1]``."""
    cos = np.einsum('nmk,nmk->nm', u[:, 1:], u[:, :-1])
    return np.arccos(np.maximum(np.minimum(cos, 1.0, out=cos), -1.0, out=cos))


def _safe_turning(shortest: np.ndarray, clearance: float) -> np.ndarray:
    """Total turning (rad) below which no two non-adjacent chords can come within ``clearance``.

    The chord directions of a curve that turns by ``L < pi`` in all lie within ``L / 2`` of
    one direction ``e``, so the curve advances along ``e`` by at least ``cos(L / 2)`` times
    each chord: two chords with one between them are at least the shortest chord times
    ``cos(L / 2)`` apart. The exact test is needed only above ``2 acos(clearance / shortest)``.
    """
    return 2.0 * np.arccos(np.minimum(1.0, clearance / np.maximum(shortest, 1e-12)))


_PAIRS: dict[int, np.ndarray] = {}


def _pair_mask(m: int) -> np.ndarray:
    """``[m, m]`` mask of the chord pairs ``i < j - 1`` (non-adjacent), cached per ``m``."""
    if m not in _PAIRS:
        _PAIRS[m] = np.triu(np.ones((m, m), bool), 2)
    return _PAIRS[m]


def _too_close(p: np.ndarray, d: np.ndarray, chord: np.ndarray, clearance: float) -> np.ndarray:
    """Whether two non-adjacent chords of each shape come closer than ``clearance``: ``[N]``.

    Only the pairs whose midpoints lie within ``clearance`` plus the shape's longest chord can
    (each chord reaches at most half its length from its midpoint); the exact
    segment-to-segment distance is computed for those alone.
    """
    mid = p[:, :-1] + 0.5 * d
    sq = np.einsum('nmk,nmk->nm', mid, mid)
    dist2 = sq[:, :, None] + sq[:, None] - 2.0 * (mid @ mid.transpose(0, 2, 1))
    reach = clearance + chord.max(axis=1)
    near = (dist2 <= (reach * reach)[:, None, None]) & _pair_mask(chord.shape[1])
    shape, i, j = np.nonzero(near)
    out = np.zeros(len(p), bool)
    if len(shape):
        dist = segment_distances(p[shape, i], d[shape, i], p[shape, j], d[shape, j])
        out[shape[dist < clearance]] = True
    return out


def segment_distances(a0: np.ndarray, da: np.ndarray, b0: np.ndarray,
                      db: np.ndarray) -> np.ndarray:
    """Shortest distances between segments ``a0 + s da`` and ``b0 + t db``, s, t in [0, 1].

    Rows of ``[K, 3]`` arrays; the clamped closest-point solution (Ericson, *Real-Time
    Collision Detection*, §5.1.9), vectorised.
    """
    r = a0 - b0
    a = np.maximum(np.einsum('kd,kd->k', da, da), 1e-24)
    e = np.maximum(np.einsum('kd,kd->k', db, db), 1e-24)
    b = np.einsum('kd,kd->k', da, db)
    c = np.einsum('kd,kd->k', da, r)
    f = np.einsum('kd,kd->k', db, r)
    denom = a * e - b * b
    s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / np.maximum(denom, 1e-300),
                                                0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a, 0.0, 1.0),
                                                            s))
    t = np.clip(t, 0.0, 1.0)
    gap = r + s[:, None] * da - t[:, None] * db
    return np.sqrt(np.einsum('kd,kd->k', gap, gap))


def reason_counts(codes: np.ndarray) -> dict[str, int]:
    """How many shapes :meth:`ShapeLimits.check` gave each reason (every reason, 0 included)."""
    counts = np.bincount(np.asarray(codes, np.int64), minlength=len(REASONS) + 1)
    return {reason: int(counts[k + 1]) for k, reason in enumerate(REASONS)}


def fit_shape_limits(points, margin: float = DEFAULT_MARGIN) -> ShapeLimits:
    """Limits learned from training shapes ``points`` ``[N, M, 3]`` (m; NaN where lost).

    The arc spacing is the median chord; the spacing tolerance, the curvature and the total
    turning limits are :data:`FIT_PERCENTILE` of the training statistic times ``margin``
    (the tolerance at least :data:`MIN_TOLERANCE`, the turning at least the default's); the
    clearance is the physical default. Markers lost by the mocap are left out.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 3 or len(p) == 0:
        raise ValueError(f'training shapes must be [N, M, 3] positions, got {p.shape}')
    if not margin >= 1.0:
        raise ValueError(f'shape limits: margin must be >= 1, got {margin}')
    d = p[:, 1:] - p[:, :-1]
    chord = np.linalg.norm(d, axis=-1)
    spacing = float(np.nanmedian(chord))
    angle = _turning_angles(d / chord[..., None])
    whole = np.isfinite(angle).all(axis=1)
    if not whole.any() or not math.isfinite(spacing) or spacing <= 0:
        raise ValueError('shape limits: no training shape has every marker tracked')
    q = FIT_PERCENTILE
    tolerance = margin * float(np.nanpercentile(np.abs(chord / spacing - 1), q))
    default = ShapeLimits()
    return ShapeLimits(
        spacing_m=spacing, spacing_tolerance=max(MIN_TOLERANCE, tolerance),
        max_curvature=margin * float(np.nanpercentile(angle, q)) / spacing,
        min_clearance_m=default.min_clearance_m,
        max_turning_rad=max(default.max_turning_rad,
                            margin * float(np.percentile(angle[whole].sum(axis=1), q))),
        source='fitted')
