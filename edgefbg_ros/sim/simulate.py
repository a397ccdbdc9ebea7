"""Simulated data sets in the docs/design.md §5 layout (issue 2 §2).

Every sample is three consecutive spectra at the frame rate, oldest first, with the markers
at the time of the newest one (docs/design.md §3: the driver publishes a sliding window).
Sessions nest in setups, setups in sensors; ids are unique across setups and sensors (see
`sessions.draw_session`, `sessions.global_setup_id`).
"""

from __future__ import annotations

import json

import numpy as np

from edgefbg_ros.errors import ConfigError, DatasetError

from ..contract import SPECTRA_PER_SAMPLE, wavelength_grid
from .fitted_fiber import source_config
from .sessions import global_setup_id
from .shapes import kappa_from_markers, load_real_labels, resample_in_time
from .twin import SessionStream, Twin
from .twin_config import SimConfig, to_dict

CHUNK_FRAMES = 4096
REAL_ROWS_HZ = 100.0 / 3.0
"""Row rate of the real recordings: each row pairs one mocap frame with 3 spectra at ~100 Hz
(physics §0: 5,812 rows in 3 min)."""
SESSION_SPACING_S = 3600
"""Start-time spacing of consecutive session ids (s): a session starts at ``start_ns`` plus
``session id x SESSION_SPACING_S`` (plus a minute per sensor)."""
START_WRAP_S = 7 * 10 ** 9
"""Start offsets wrap at ~220 years so every stamp fits int64 (9.2e18 ns) after the presets'
``start_ns`` (1.7e18): setup indices above ~200 (session ids ~2e6 x 1 h) would overflow.
Offsets below it, every setup index up to ~190, are unchanged; wrapped sessions may overlap
others in time, which no tool relies on (splits and pairing go by session ids)."""


def _session_arrays(stream: SessionStream, n_frames: int, rate_hz: float, start_ns: int):
    chunks = []
    left = n_frames
    while left > 0:
        n = min(CHUNK_FRAMES, left)
        chunks.append(stream.next(n))
        left -= n
    spectra = np.concatenate([c.spectra for c in chunks])
    k = SPECTRA_PER_SAMPLE
    windows = np.lib.stride_tricks.sliding_window_view(spectra, k, axis=0)
    newest = slice(k - 1, None)
    frame_idx = np.arange(k - 1, n_frames)
    return {
        'spectra': np.ascontiguousarray(np.swapaxes(windows, 1, 2)),
        'points': np.concatenate([c.markers for c in chunks])[newest],
        'stamp_ns': start_ns + np.rint(frame_idx * 1e9 / rate_hz).astype(np.int64),
        'truth_points': np.concatenate([c.truth_markers for c in chunks])[newest],
        'truth_kappa': np.concatenate([c.truth_kappa for c in chunks])[newest],
        'truth_temperature': np.concatenate([c.truth_temperature for c in chunks])[newest],
    }


def real_shape_sources(real_shapes, cfg: SimConfig, n_frames: int,
                       rate_hz: float) -> list[np.ndarray]:
    """Curvature fields ``[T, M, 2]`` at ``rate_hz`` of each real recording, at most ``n_frames``.

    The fitted curvature of its markers (`shapes.kappa_from_markers`), resampled in time.
    ``real_shapes``: a path or name (`shapes.load_real_labels`) or a list of ``[T, K, 3]``
    marker arrays (m).
    """
    labels = real_shapes if isinstance(real_shapes, list) else load_real_labels(real_shapes)
    rows = int(np.ceil(n_frames * REAL_ROWS_HZ / rate_hz)) + 1
    return [resample_in_time(kappa_from_markers(lab[:rows], cfg.fiber), REAL_ROWS_HZ, rate_hz)
            for lab in labels]


def real_shape_windows(real_shapes, cfg: SimConfig, sessions: int, n_frames: int,
                       rate_hz: float) -> list[np.ndarray]:
    """Each recording's ``sessions`` consecutive stretches of ``n_frames`` frames, in order.

    Consecutive stretches share the two frames that a sample's three spectra span
    (``SPECTRA_PER_SAMPLE``), so their samples tile the recording without a gap or a
    repeat. The last stretch may be shorter; a recording that cannot give every stretch at
    least one sample is refused, naming its length.
    """
    step = n_frames - (SPECTRA_PER_SAMPLE - 1)
    needed = (sessions - 1) * step + n_frames
    windows = []
    for r, src in enumerate(real_shape_sources(real_shapes, cfg, needed, rate_hz)):
        if len(src) < (sessions - 1) * step + SPECTRA_PER_SAMPLE:
            raise DatasetError(f'real-shape recording {r} holds {len(src) / rate_hz:.1f} s: too '
                               f'short for {sessions} sessions of {step / rate_hz:g} s')
        windows += [src[w * step:w * step + n_frames] for w in range(sessions)]
    return windows


def simulate_dataset(preset: str | SimConfig = 'paper', sessions: int = 2, seconds: float = 10.0,
                     rate_hz: float = 100.0, seed: int = 0, setups: int | None = None, *,
                     first_setup: int = 0, sensors: int = 1, first_sensor: int = 0,
                     real_shapes=None, **overrides) -> dict:
    """Simulate ``sensors`` x ``setups`` x ``sessions`` recordings of ``seconds`` each.

    Args:
        preset: name of a preset (`presets.PRESETS`), a fitted-fiber file (``FIBER.yaml``,
            `fitted_fiber`: that fiber, as sensor ``fiber.sensor``, on its preset) or a
            `SimConfig`.
        sessions: recordings per setup.
        seconds: samples per session = seconds x rate_hz (real shapes: at most that long).
        rate_hz: frame rate (Hz); consecutive samples overlap by two spectra.
        seed: seeds the sessions (shapes, drifts, noise); sensors and setups are seeded by
            ``hardware_seed`` and their ids, so another ``seed`` gives new sessions of the
            same setups of the same sensors.
        setups: setups (lab days) per sensor, indices ``first_setup ..``; None means 1.
        first_setup: index of the first setup of each sensor.
        sensors: number of sensors (physical fibers), ids ``first_sensor ..``; sensor 0 is
            the preset's reference fiber (`twin.Twin`).
        first_sensor: id of the first sensor.
        real_shapes: a path (see `shapes.load_real_labels`) or a list of ``[T, K, 3]`` marker
            arrays (m) that drive the sessions instead of random shapes: each recording gives
            every setup ``sessions`` sessions, its consecutive stretches of ``seconds`` (the
            last may be shorter; a recording too short for all of them is refused).
        **overrides: ``section__field=value`` settings on top of the preset.

    Returns the docs/design.md §5 keys (``sensor`` only when a sensor other than 0 is in the
    set: absent means all 0) plus ``truth_points`` (noise-free markers), ``truth_kappa``
    (Bishop curvature at the planes, 1/m) and ``truth_temperature`` (K). Setup ids are global
    (`sessions.global_setup_id`): sensor k's setups are ``k * setups_per_sensor + index``.
    """
    fiber = None
    if isinstance(preset, SimConfig):
        cfg = preset
        if overrides:
            raise ValueError('pass overrides with a preset name, not with a SimConfig')
    else:
        cfg, fiber = source_config(preset, **overrides)
    if fiber is not None:
        if sensors != 1:
            raise ConfigError(f'{preset} is one fitted fiber: simulate it with sensors=1')
        first_sensor = fiber.sensor
    n_setups = 1 if setups is None else int(setups)
    if n_setups < 1 or sessions < 1 or sensors < 1:
        raise ConfigError(f'need at least one sensor, setup and session, got {sensors}, '
                          f'{n_setups}, {sessions}')
    if first_sensor < 0 or first_setup < 0:
        raise ConfigError(f'first_sensor and first_setup must be >= 0, got {first_sensor}, '
                          f'{first_setup}')
    last_session = global_setup_id(cfg, first_sensor + sensors - 1,
                                   first_setup + n_setups - 1) * 10000 + 9999
    if last_session > np.iinfo(np.int32).max:
        raise ConfigError(f'sensor ids up to {first_sensor + sensors - 1} overflow the int32 '
                          'session ids; use fewer sensors or a smaller sensor.setups_per_sensor')
    if not seconds > 0 or not rate_hz > 0:
        raise ConfigError(f'seconds and rate_hz must be positive, got {seconds}, {rate_hz}')
    n_frames = int(round(seconds * rate_hz)) + SPECTRA_PER_SAMPLE - 1
    sources = (None if real_shapes is None
               else real_shape_windows(real_shapes, cfg, sessions, n_frames, rate_hz))
    sensor_slots = cfg.sensor.setups_per_sensor * 10000
    parts, ids = [], []
    for sensor in range(first_sensor, first_sensor + sensors):
        twin = Twin(cfg, sensor, gratings=None if fiber is None else fiber.gratings)
        for j in range(first_setup, first_setup + n_setups):
            setup_id = twin.setup_id(j)
            for k in range(sessions if sources is None else len(sources)):
                src = None if sources is None else sources[k]
                stream = SessionStream(twin, setup_id, seed, k, rate_hz, kappa_source=src)
                frames = n_frames if src is None else len(src)
                if frames < SPECTRA_PER_SAMPLE:
                    raise ConfigError(f'session {k} too short: {frames} frames')
                sid = stream.session.session_id
                offset_s = (sid % sensor_slots) * SESSION_SPACING_S + sensor * 60
                start = cfg.start_ns + (offset_s % START_WRAP_S) * 10**9
                part = _session_arrays(stream, frames, rate_hz, start)
                parts.append(part)
                ids.append(np.array([[sid, setup_id, sensor]], np.int32).repeat(
                    len(part['stamp_ns']), axis=0))
    out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    out['spectra'] = out['spectra'].astype(np.float32)
    out['points'] = out['points'].astype(np.float32)
    out['wavelengths'] = wavelength_grid()
    ids = np.concatenate(ids)
    out['session'], out['setup'] = ids[:, 0].copy(), ids[:, 1].copy()
    order = ['spectra', 'wavelengths', 'points', 'stamp_ns', 'session', 'setup']
    if ids[:, 2].any():
        out['sensor'] = ids[:, 2].copy()
        order.append('sensor')
    order.append('meta')
    out['meta'] = json.dumps({
        'source': 'edgefbg_ros.sim', 'preset': cfg.name, 'seed': int(seed),
        **({'fitted_fiber': str(preset)[:200]} if fiber is not None else {}),
        'sessions_per_setup': int(sessions), 'setups': n_setups, 'first_setup': first_setup,
        'sensors': int(sensors), 'first_sensor': int(first_sensor),
        'seconds': float(seconds), 'rate_hz': float(rate_hz),
        'real_shapes': None if real_shapes is None else str(real_shapes)[:200],
        'config': to_dict(cfg)}, sort_keys=True)
    return {k: out[k] for k in order} | {k: v for k, v in out.items() if k not in order}
