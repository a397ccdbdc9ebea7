"""The forward model of one sensor, and a streamable recording session (physics §5).

`Twin` holds everything fixed for one physical sensor (gratings, spectrometer, bend-loss
table) and turns curvature fields into spectra. `SessionStream` produces consecutive frames
of one recording: shapes, drifts, spectra and mocap markers, chunk after chunk, so the data
set writer and the live driver share one code path.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.errors import ConfigError

from .optics import (
    BendLossTable,
    Gratings,
    draw_gratings,
    fiber_jones,
    grating_response,
    plane_curvature,
    polarization_factor,
    round_trip_loss,
)
from .sessions import Drifts, Session, draw_session, draw_setup, global_setup_id
from .shapes import ShapeGenerator, markers_from_kappa, mocap_observe
from .spectrometer import Spectrometer
from .twin_config import SimConfig


@dataclass
class Frames:
    """A chunk of consecutive frames of one session."""

    spectra: np.ndarray
    """float32 [T, 125] counts, dark-subtracted."""
    markers: np.ndarray
    """float32 [T, 21, 3] mocap markers (m), NaN where lost."""
    truth_markers: np.ndarray
    """float32 [T, 21, 3] noise-free marker centres (m)."""
    truth_kappa: np.ndarray
    """float32 [T, 5, 2] Bishop curvature at the planes (1/m)."""
    truth_temperature: np.ndarray
    """float32 [T] temperature offset (K)."""


@dataclass
class State:
    """What a recording's frames are computed from (`SessionStream.advance`)."""

    kappa: np.ndarray
    """float [T, M, 2] Bishop curvature at the segment midpoints (1/m)."""
    drift: np.ndarray
    """float [T, 5] the within-session drifts (`sessions.Drifts.next`)."""
    wl_jitter: np.ndarray
    """float [T] per-frame wavelength jitter (nm)."""


class Twin:
    """Fixed constants of physical sensor ``sensor``, drawn from ``cfg.hardware_seed``.

    Sensor 0 is the preset's reference fiber; sensor k > 0 draws its own fiber from
    ``(hardware_seed, k)`` alone (`SensorConfig`), so it is the same fiber in every data set
    and a held-out sensor stays held out. ``gratings`` (a fiber fitted to recordings,
    `fitted_fiber`) replaces the drawn fiber; ``sensor`` then only numbers its setups. The
    interrogator (source, spectrometer pixel pattern) is the preset's for every sensor: a new
    fiber on the same instrument.
    """

    def __init__(self, cfg: SimConfig, sensor: int = 0, gratings: Gratings | None = None):
        if sensor < 0:
            raise ConfigError(f'sensor id must be >= 0, got {sensor}')
        self.cfg = cfg
        self.sensor = int(sensor)
        rng = np.random.default_rng([cfg.hardware_seed, 15485863])
        self.gratings = draw_gratings(cfg.fiber, rng)
        if gratings is not None:
            self.gratings = gratings
        elif sensor:
            fiber_rng = np.random.default_rng([cfg.hardware_seed, 15485863, sensor])
            self.gratings = draw_gratings(cfg.fiber, fiber_rng, cfg.sensor)
        self.spectrometer = Spectrometer(cfg, self.gratings, rng)
        self.loss = BendLossTable(cfg.optics, self.gratings.bragg_nm)

    def with_gratings(self, gratings: Gratings) -> Twin:
        """The same instrument and bend-loss table with another fiber's gratings.

        The fit's trial fibers (`twin_fit`): the table's wavelength dependence is kept from
        this twin, which is exact to well below the fit's resolution for sub-nm changes.
        """
        other = copy.copy(self)
        other.gratings = gratings
        other.spectrometer = self.spectrometer.with_gratings(gratings)
        return other

    def setup_id(self, index: int) -> int:
        """Global id of this sensor's setup number ``index`` (`sessions.global_setup_id`)."""
        return global_setup_id(self.cfg, self.sensor, index)

    def neutral_session(self) -> Session:
        """A session with no polarization transform, twist, loss or gain (for figures/tests)."""
        n = len(self.gratings.bragg_nm)
        setup = dataclasses.replace(draw_setup(self.cfg, 0), twist_rate=0.0, base_twist=0.0,
                                    analyser_angle=0.0, wavelength_offset=0.0)
        return Session(setup, 0, (np.ones(n, complex), np.zeros(n, complex)), 0.0, 1.0, 0.0)

    def static_spectrum(self, kappa: np.ndarray, session: Session | None = None,
                        temperature_k: float = 0.0) -> np.ndarray:
        """Noise-free counts ``[..., 125]`` for fixed shapes ``kappa [..., M, 2]``."""
        kappa = np.asarray(kappa, float)
        flat = kappa.reshape((-1,) + kappa.shape[-2:])
        drift = np.zeros((len(flat), 5))
        drift[:, 0] = temperature_k
        out = self.expected_spectra(flat, session or self.neutral_session(), drift)
        return out.reshape(kappa.shape[:-2] + (out.shape[-1],))

    def planes_of(self, kappa: np.ndarray) -> np.ndarray:
        """Bishop curvature ``[T, 5, 2]`` at the planes of a field ``[T, M, 2]``.

        The mean of the two segments around each plane: what ``truth_kappa`` reports.
        """
        seg = self.gratings.plane_segment
        return 0.5 * (kappa[:, seg] + kappa[:, np.maximum(seg - 1, 0)])

    def line_areas(self, spectra: np.ndarray, half_bins: int = 3) -> np.ndarray:
        """Counts summed over the ``2 half_bins + 1`` bins around each Bragg line ``[..., 15]``.

        Unlike the highest bin, the sum hardly depends on where the line falls between bins.
        """
        wl = self.spectrometer.wl
        centre = np.argmin(np.abs(wl[None, :] - self.gratings.bragg_nm[:, None]), axis=1)
        near = np.abs(np.arange(len(wl))[None, :] - centre[:, None]) <= half_bins
        return np.asarray(spectra) @ near.T.astype(float)

    def expected_spectra(self, kappa: np.ndarray, session: Session, drift: np.ndarray,
                         wl_jitter: np.ndarray | None = None, *, polarization: bool = True,
                         line_gain: np.ndarray | None = None) -> np.ndarray:
        """Noise-free counts ``[T, 125]`` for Bishop curvature ``kappa [T, M, 2]``.

        ``drift [T, 5]``: temperature (K), twist (rad), relative power, SLED shift (nm),
        wavelength-calibration drift (nm); the session's calibration offset is added to the
        last, and ``wl_jitter [T]`` (nm) per frame. The fit's model of a recording
        (`twin_fit`) turns the polarization chain off (``polarization=False``: each line
        detected at the chain's reference fraction) and gives each line a day's gain
        ``line_gain [15]`` instead.
        """
        cfg, gr = self.cfg, self.gratings
        s = gr.plane_s
        twist = (session.twist_offset + drift[:, 1:2]
                 + session.setup.twist_rate * s[None, :])
        k_mat = plane_curvature(kappa, gr, twist)
        power, shift = grating_response(cfg, gr, k_mat, drift[:, 0])
        mag = np.linalg.norm(kappa, axis=-1)
        power = power * round_trip_loss(mag, cfg.fiber, gr, self.loss)
        if polarization:
            fa, fb = fiber_jones(cfg, gr, kappa, session.setup.twist_rate)
            power = power * polarization_factor(cfg, gr, fa, fb, session.lead,
                                                session.setup.analyser_angle,
                                                twist[:, gr.plane])
        else:
            power = power * self.spectrometer.pol_ref
        if line_gain is not None:
            power = power * line_gain
        calib = session.wavelength_offset + drift[:, 4]
        if wl_jitter is not None:
            calib = calib + wl_jitter
        shift = shift + calib[:, None]
        return self.spectrometer.expected_counts(power, shift, drift, session.gain,
                                                 session.setup.back_reflection)


class SessionStream:
    """Consecutive frames of one recording of ``setup_id``; `next(n)` continues it."""

    def __init__(self, twin: Twin, setup_id: int, seed: int, index: int, rate_hz: float,
                 kappa_source=None):
        cfg = twin.cfg
        self.twin = twin
        self.session = draw_session(cfg, draw_setup(cfg, setup_id), twin.gratings, seed, index)
        # one generator per process, so the frames do not depend on the block sizes asked for
        rngs = np.random.default_rng([seed, 1299709, setup_id, index]).spawn(7)
        (shape_rng, drift_rng, dark_rng, self.rng_jitter, self.rng_noise, self.rng_mocap,
         self.rng_dropout) = rngs
        self.rate_hz = rate_hz
        self.shapes = (ShapeGenerator(cfg.shape, cfg.fiber, rate_hz, shape_rng)
                       if kappa_source is None else None)
        self.kappa_source = kappa_source
        self.pos = 0
        self.drifts = Drifts(cfg, rate_hz, drift_rng)
        self.dark_ref = twin.spectrometer.dark_reference(dark_rng)

    def remaining(self) -> int | None:
        """Frames left when driven by a finite (real) shape sequence, else None."""
        return None if self.kappa_source is None else len(self.kappa_source) - self.pos

    def advance(self, n: int) -> State:
        """The true state of the next ``n`` frames, without optics, readout or mocap.

        `next` is this plus the spectra and markers; a benchmark that needs the state behind
        each spectrum (the information limit, benchmarks/bench_spectral_limit.py) calls it.
        """
        if self.shapes is not None:
            kappa = self.shapes.next(n)
        else:
            kappa = self.kappa_source[self.pos:self.pos + n]
            if len(kappa) < n:
                raise ValueError(f'real shape sequence exhausted ({self.remaining()} left)')
            self.pos += n
        drift = self.drifts.next(n)
        jitter = self.rng_jitter.normal(0, self.twin.cfg.spectrometer.wavelength_jitter_nm, n)
        return State(kappa, drift, jitter)

    def next(self, n: int) -> Frames:
        """The next ``n`` frames."""
        cfg = self.twin.cfg
        state = self.advance(n)
        kappa, drift = state.kappa, state.drift
        expected = self.twin.expected_spectra(kappa, self.session, drift, state.wl_jitter)
        spectra = self.twin.spectrometer.read_out(expected, self.rng_noise, self.dark_ref,
                                                  self.session.noise_scale)
        markers, _ = markers_from_kappa(kappa, cfg.fiber, cfg.mocap)
        observed = mocap_observe(markers, cfg.mocap, self.rng_mocap, self.rng_dropout)
        k_planes = self.twin.planes_of(kappa)
        return Frames(spectra, observed.astype(np.float32), markers.astype(np.float32),
                      k_planes.astype(np.float32), drift[:, 0].astype(np.float32))
