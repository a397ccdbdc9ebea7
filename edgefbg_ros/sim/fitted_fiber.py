"""A fiber fitted to a user's recordings, as a file the twin reads (docs/design.md §5a).

``edgefbg twin fit`` (`twin_fit`) writes it; ``edgefbg train --data sim:FIBER.yaml`` and
``edgefbg simulate --fiber FIBER.yaml`` read it: the twin then simulates new days of *that*
fiber (its 15 gratings and 5 plane positions) on the preset's instrument, with the preset's
lab-day model drawing the routing, connectors and polarization (physics §5). The file is
YAML, so that a user can read and diff it; its keys are in docs/design.md §5a.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from edgefbg_ros.errors import FileContentError

from .optics import Gratings, _plane_segments
from .presets import PRESETS, get_preset

FORMAT = 'edgefbg_fitted_fiber'
VERSION = 1
SUFFIXES = ('.yaml', '.yml')
"""A ``sim:`` source ending in one of these is a fitted-fiber file, not a preset name."""
GRATING_KEYS = ('plane', 'azimuth_deg', 'bragg_nm', 'reflectivity', 'sensitivity')


class FittedFiberError(FileContentError):
    """A fitted-fiber file that is missing, unreadable or breaks docs/design.md §5a."""


@dataclass
class FittedFiber:
    """The fitted constants of one physical fiber and how well they explain its recordings."""

    preset: str
    """The preset whose instrument, optics and lab-day model the fiber is simulated with."""
    sensor: int
    """The fiber's sensor id (`sessions.global_setup_id` numbers its simulated setups)."""
    gratings: Gratings
    fit: dict = field(default_factory=dict)
    """The fit's report (residual against noise, per recording day constants, data)."""

    def to_dict(self) -> dict:
        g = self.gratings
        return {'format': FORMAT, 'version': VERSION, 'preset': self.preset,
                'sensor': int(self.sensor),
                'gratings': {'plane': [int(p) for p in g.plane],
                             'azimuth_deg': _floats(np.rad2deg(g.azimuth), 3),
                             'bragg_nm': _floats(g.bragg_nm, 4),
                             'reflectivity': _floats(g.reflectivity, 5),
                             'sensitivity': _floats(g.sensitivity, 4)},
                'plane_s_m': _floats(g.plane_s, 4),
                'fit': self.fit}


def _floats(values, digits: int) -> list[float]:
    return [round(float(v), digits) for v in np.asarray(values).ravel()]


def is_fiber_file(source: str) -> bool:
    """True when a ``sim:`` source names a fitted-fiber file rather than a preset."""
    return str(source).lower().endswith(SUFFIXES)


def fiber_digest(path: str | Path) -> str:
    """The first 16 hex digits of the file's SHA-256: which fitted fiber a stream simulated."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def save_fitted_fiber(path: str | Path, fiber: FittedFiber) -> Path:
    """Write ``fiber`` to ``path`` (YAML); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(fiber.to_dict(), sort_keys=False, default_flow_style=None,
                                   width=100), 'utf8')
    return path


def gratings_from(fiber_cfg, plane, azimuth_deg, bragg_nm, reflectivity, sensitivity,
                  plane_s) -> Gratings:
    """A `Gratings` from the file's values; the plane segments follow from the positions."""
    plane_s = np.asarray(plane_s, float)
    return Gratings(np.asarray(plane, int), np.deg2rad(np.asarray(azimuth_deg, float)),
                    np.asarray(bragg_nm, float), np.asarray(reflectivity, float),
                    np.asarray(sensitivity, float), _plane_segments(fiber_cfg, plane_s),
                    plane_s)


def load_fitted_fiber(path: str | Path) -> FittedFiber:
    """Read a fitted-fiber file; `FittedFiberError` names the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FittedFiberError(f'{path}: fitted-fiber file not found (write one with '
                               '`edgefbg twin fit`)')
    try:
        doc = yaml.safe_load(path.read_text('utf8'))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise FittedFiberError(f'{path}: not a YAML file ({type(exc).__name__})') from None
    if not isinstance(doc, dict) or doc.get('format') != FORMAT:
        raise FittedFiberError(f'{path}: not a fitted-fiber file (format is not {FORMAT!r})')
    if doc.get('version') != VERSION:
        raise FittedFiberError(f'{path}: fitted-fiber version {doc.get("version")!r}, this '
                               f'package reads {VERSION}')
    preset = doc.get('preset')
    if preset not in PRESETS:
        raise FittedFiberError(f'{path}: unknown preset {preset!r} (one of {sorted(PRESETS)})')
    cfg = get_preset(preset)
    gr = doc.get('gratings')
    n = len(cfg.fiber.plane_s) * len(cfg.fiber.grating_azimuth_deg)
    planes = len(cfg.fiber.plane_s)
    if not isinstance(gr, dict) or any(k not in gr for k in GRATING_KEYS):
        raise FittedFiberError(f'{path}: gratings need the keys {", ".join(GRATING_KEYS)}')
    try:
        values = {k: np.asarray(gr[k], float) for k in GRATING_KEYS}
        plane_s = np.asarray(doc.get('plane_s_m'), float)
        sensor = int(doc.get('sensor', 0))
    except (TypeError, ValueError):
        raise FittedFiberError(f'{path}: gratings, plane_s_m and sensor must be numbers') \
            from None
    bad = [k for k, v in values.items() if v.shape != (n,) or not np.isfinite(v).all()]
    if bad:
        raise FittedFiberError(f'{path}: {", ".join(bad)} must each hold {n} finite numbers')
    if (plane_s.shape != (planes,) or not np.isfinite(plane_s).all()
            or (plane_s <= 0).any() or (plane_s >= cfg.fiber.length).any()
            or (np.diff(plane_s) <= 0).any()):
        raise FittedFiberError(f'{path}: plane_s_m must be {planes} increasing positions '
                               f'inside the fiber (0, {cfg.fiber.length} m)')
    if set(values['plane'].astype(int)) != set(range(planes)):
        raise FittedFiberError(f'{path}: gratings.plane must number the planes 0..{planes - 1}')
    if not ((values['reflectivity'] > 0) & (values['reflectivity'] < 1)).all():
        raise FittedFiberError(f'{path}: reflectivity must lie in (0, 1)')
    if not (values['sensitivity'] >= 0).all() or sensor < 0:
        raise FittedFiberError(f'{path}: sensitivity and sensor must not be negative')
    return FittedFiber(preset, sensor, gratings_from(cfg.fiber, plane_s=plane_s, **values),
                       doc.get('fit') or {})


def source_config(source: str, **overrides):
    """``(SimConfig, FittedFiber | None)`` of a ``sim:`` source: a preset name or a fiber file.

    A fitted fiber is simulated with its own preset's constants plus ``overrides``.
    """
    if is_fiber_file(source):
        fiber = load_fitted_fiber(source)
        return get_preset(fiber.preset, **overrides), fiber
    return get_preset(source, **overrides), None

