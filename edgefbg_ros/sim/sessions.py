"""Two-level nuisances: setups (lab days) and sessions (recordings) (issue 2 §2).

Setups nest in sensors (`global_setup_id`). A *setup* draws the large constants:
spectrometer analyser orientation, the lead fiber and connector's polarization transform,
connector loss, the fiber's twist in its tube, the back-reflection level. A *session*
perturbs them mildly (input polarization, twist by a degree or two, temperature offset and
drift, source power and wavelength drift). The draws are seeded by ``(hardware_seed, setup
id)`` and ``(seed, setup id, session index)``, so data sets simulated with different seeds
share the same setups and contain new sessions of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edgefbg_ros.errors import ConfigError

from .optics import Gratings, _su2_mul, _su2_retarder
from .twin_config import SimConfig


@dataclass(frozen=True)
class Setup:
    """Constants of one lab day."""

    setup_id: int
    analyser_angle: float
    lead_rotation: float
    lead_retardance: float
    lead_axis: float
    connector_gain: float
    base_twist: float
    twist_rate: float
    back_reflection: float
    wavelength_offset: float
    """Spectrometer wavelength-calibration offset of the lab day (nm)."""


@dataclass(frozen=True)
class Session:
    """One recording on a setup, with its slow drifts as per-frame time series."""

    setup: Setup
    session_id: int
    lead: tuple[np.ndarray, np.ndarray]
    """SU(2) (a, b) of the lead/connector at each grating's wavelength, perturbed."""
    twist_offset: float
    gain: float
    wavelength_offset: float
    """Wavelength-calibration offset at the session's start (nm): the setup's plus a change."""
    noise_scale: float = 1.0
    """Factor on the read-out's random part (`NuisanceConfig.session_noise_log_sd`)."""


def global_setup_id(cfg: SimConfig, sensor: int, index: int) -> int:
    """Id of setup ``index`` of ``sensor``: ``sensor * setups_per_sensor + index``.

    Ids are global, so a setup's constants (drawn from its id) belong to one sensor only and
    session ids (`draw_session`) stay unique across sensors; sensor 0's ids are the indices.
    """
    stride = cfg.sensor.setups_per_sensor
    if not 0 <= index < stride:
        raise ConfigError(f'setup index {index} outside 0..{stride - 1} '
                          '(sensor.setups_per_sensor)')
    return int(sensor) * stride + int(index)


def draw_setup(cfg: SimConfig, setup_id: int) -> Setup:
    """Draw the constants of setup ``setup_id`` (deterministic in hardware_seed and id)."""
    nz = cfg.nuisance
    rng = np.random.default_rng([cfg.hardware_seed, 7919, setup_id])
    return Setup(
        setup_id=setup_id,
        analyser_angle=np.deg2rad(rng.uniform(0, nz.analyser_angle_deg)),
        lead_rotation=np.deg2rad(rng.uniform(0, nz.input_polarization_deg)),
        lead_retardance=rng.uniform(0, nz.lead_retardance_rad),
        lead_axis=rng.uniform(0, np.pi),
        connector_gain=10 ** (-abs(rng.normal(0, nz.connector_loss_db)) / 10),
        base_twist=np.deg2rad(rng.normal(0, nz.base_twist_deg)),
        twist_rate=np.deg2rad(rng.normal(0, nz.twist_rate_deg_per_m)),
        back_reflection=rng.lognormal(0, nz.back_reflection),
        wavelength_offset=rng.normal(0, nz.setup_wavelength_offset_nm),
    )


def _random_su2(rng: np.random.Generator, angle_sd_rad: float):
    """A small random rotation of the Poincaré sphere (axis uniform, angle ~ N(0, sd))."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = 0.5 * rng.normal(0, angle_sd_rad)
    return (np.cos(half) - 1j * np.sin(half) * axis[0],
            np.sin(half) * (axis[2] - 1j * axis[1]))


def draw_session(cfg: SimConfig, setup: Setup, gr: Gratings, seed: int, index: int) -> Session:
    """Draw session ``index`` of ``setup``; its id is unique across setups and seeds < 100."""
    nz = cfg.nuisance
    rng = np.random.default_rng([seed, 104729, setup.setup_id, index])
    ret_a, ret_b = _su2_retarder(setup.lead_retardance * 840.0 / gr.bragg_nm,
                                 np.full(len(gr.bragg_nm), setup.lead_axis))
    rot_a, rot_b = np.cos(setup.lead_rotation), np.sin(setup.lead_rotation)
    pa, pb = _random_su2(rng, np.deg2rad(nz.session_polarization_deg))
    la, lb = _su2_mul(*_su2_mul(ret_a, ret_b, rot_a, rot_b), pa, pb)
    return Session(
        setup=setup,
        session_id=int(setup.setup_id * 10000 + (seed % 100) * 100 + index),
        lead=(la, lb),
        twist_offset=setup.base_twist + np.deg2rad(rng.normal(0, nz.session_twist_deg)),
        gain=setup.connector_gain * (1 + rng.normal(0, nz.session_gain)),
        wavelength_offset=setup.wavelength_offset + rng.normal(0, nz.session_wavelength_offset_nm),
        noise_scale=(float(np.exp(rng.normal(0, nz.session_noise_log_sd)))
                     if nz.session_noise_log_sd > 0 else 1.0),
    )


class Drifts:
    """Slow within-session random walks, streamable.

    Temperature, twist, source power and centre, wavelength calibration.
    """

    def __init__(self, cfg: SimConfig, rate_hz: float, rng: np.random.Generator):
        self.rng = rng
        scale = np.sqrt(1.0 / (rate_hz * 60.0))
        nz, src = cfg.nuisance, cfg.source
        self.step = scale * np.array([nz.temperature_drift_k, np.deg2rad(nz.twist_drift_deg),
                                      src.power_drift, src.center_drift_nm,
                                      nz.wavelength_drift_nm])
        self.state = np.array([rng.normal(0, nz.session_temperature_k), 0.0, 0.0, 0.0, 0.0])

    def next(self, n: int) -> np.ndarray:
        """``[n, 5]``: temperature (K), twist (rad), power, SLED shift, calibration drift (nm)."""
        walk = np.cumsum(self.rng.standard_normal((n, 5)) * self.step, axis=0) + self.state
        self.state = walk[-1]
        return walk
