"""Named simulator presets: ``paper`` (default), ``smooth``, ``ideal``, ``harsh``, ``real_shapes``.

``paper`` is the central values of the physics notes (`twin_config.py` defaults), with the
realistic shape prior (`shapes.REAL_LIKE`: the real recordings' structure between the sensing
planes, the default since 2026-12-24, issue 35 item 1). ``smooth`` is ``paper`` with the smooth
prior `shapes.SMOOTH`, the default until 2026-12-24: what every shipped model through that
date, its card and the figures of docs/experiments/ before it were made on (a ``paper`` in
those records is today's ``smooth``; a data set's ``meta.config.shape`` says which prior made
it). ``ideal`` switches every nuisance off and lowers the noise: what a perfectly repeatable
lab would record, used to separate the method's own limits from the nuisances'. ``harsh``
widens the nuisances toward the pessimistic end of the notes' ranges (issue 2 §2).
``real_shapes`` is ``paper`` under its former name (the realistic prior before it became the
default), kept so commands and data sets that name it still work.
"""

from __future__ import annotations

from edgefbg_ros.errors import ConfigError

from .shapes import REAL_LIKE, SMOOTH
from .twin_config import SimConfig, to_dict, with_overrides

_IDEAL = {
    'fiber__azimuth_spread_deg': 0.0, 'fiber__bragg_spread_nm': 0.0,
    'fiber__reflectivity_spread': 0.0, 'fiber__sensitivity_spread': 0.0,
    'fiber__grating_pdr': 0.0,
    'optics__extra_loss_db_per_m': 0.0, 'optics__bend_birefringence_coeff': 0.0,
    'source__ripple_db': 0.0, 'source__degree_of_polarization': 0.0,
    'source__power_drift': 0.0, 'source__center_drift_nm': 0.0,
    'spectrometer__prnu': 0.0, 'spectrometer__read_noise_e': 5.0,
    'spectrometer__electrons_per_count': 20.0, 'spectrometer__wavelength_jitter_nm': 0.0,
    'spectrometer__pdl': 0.0, 'spectrometer__pdl_slope_per_nm': 0.0,
    'spectrometer__dark_pattern': 0.0,
    'mocap__noise': 0.05e-3, 'mocap__dropout': 0.0,
    'nuisance__analyser_angle_deg': 0.0, 'nuisance__input_polarization_deg': 0.0,
    'nuisance__lead_retardance_rad': 0.0, 'nuisance__connector_loss_db': 0.0,
    'nuisance__base_twist_deg': 0.0, 'nuisance__twist_rate_deg_per_m': 0.0,
    'nuisance__back_reflection': 0.0, 'nuisance__session_polarization_deg': 0.0,
    'nuisance__session_twist_deg': 0.0, 'nuisance__session_temperature_k': 0.0,
    'nuisance__temperature_drift_k': 0.0, 'nuisance__twist_drift_deg': 0.0,
    'nuisance__session_gain': 0.0, 'nuisance__setup_wavelength_offset_nm': 0.0,
    'nuisance__session_wavelength_offset_nm': 0.0, 'nuisance__wavelength_drift_nm': 0.0,
}

_HARSH = {
    'fiber__azimuth_spread_deg': 10.0, 'fiber__sensitivity_spread': 0.35,
    'optics__extra_loss_db_per_m': 2.0, 'source__ripple_db': 0.3,
    'source__power_drift': 0.01, 'source__center_drift_nm': 0.4,
    'spectrometer__prnu': 0.01, 'spectrometer__read_noise_e': 50.0,
    'spectrometer__wavelength_jitter_nm': 0.005, 'spectrometer__pdl': 0.4,
    'mocap__noise': 0.3e-3, 'mocap__dropout': 0.01,
    'nuisance__base_twist_deg': 30.0, 'nuisance__session_polarization_deg': 6.0,
    'nuisance__session_twist_deg': 3.0, 'nuisance__session_temperature_k': 3.0,
    'nuisance__temperature_drift_k': 1.0, 'nuisance__twist_drift_deg': 1.5,
    'nuisance__session_gain': 0.05, 'nuisance__setup_wavelength_offset_nm': 0.05,
    'nuisance__session_wavelength_offset_nm': 0.03, 'nuisance__wavelength_drift_nm': 0.03,
}

PRESETS = ('paper', 'smooth', 'ideal', 'harsh', 'real_shapes')


def get_preset(name: str = 'paper', **overrides) -> SimConfig:
    """The configuration of preset ``name`` with optional ``section__field`` overrides."""
    if name == 'paper':
        cfg = SimConfig()
    elif name == 'ideal':
        cfg = with_overrides(SimConfig(name='ideal'), **_IDEAL)
    elif name == 'harsh':
        cfg = with_overrides(SimConfig(name='harsh'), **_HARSH)
    elif name == 'smooth':
        cfg = SimConfig(name='smooth', shape=SMOOTH)
    elif name == 'real_shapes':
        cfg = SimConfig(name='real_shapes', shape=REAL_LIKE)
    else:
        raise ConfigError(f'unknown simulator preset {name!r}; choose one of {", ".join(PRESETS)}')
    return with_overrides(cfg, **overrides) if overrides else cfg


def preset_of(meta: dict) -> str:
    """The preset that simulates more of a simulated data set, from its ``meta`` (§5).

    Its ``preset`` name, except a ``paper`` set simulated while ``paper`` had the smooth prior
    (its ``config.shape`` is `shapes.SMOOTH`): that is today's ``smooth``.
    """
    name = meta.get('preset') or 'paper'
    shape = (meta.get('config') or {}).get('shape') or {}
    smooth = to_dict(get_preset('smooth'))['shape']
    # fields a configuration of its date did not have yet are not compared
    if name in ('paper', 'real_shapes') and shape and all(
            shape[k] == v for k, v in smooth.items() if k in shape):
        return 'smooth'
    return name
