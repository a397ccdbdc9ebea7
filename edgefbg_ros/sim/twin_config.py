"""Every physical constant of the digital twin, named, documented and overridable.

Sections cite the physics note (``docs/physics.md``) as "physics §x". Values are the
`paper` preset's central values; `presets.py` derives `ideal` and `harsh` from them.
Units: SI (m, s, K) unless the name says otherwise (``_nm``, ``_um``, ``_deg``, ``_db``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from edgefbg_ros.errors import ConfigError


@dataclass(frozen=True)
class FiberConfig:
    """Sensor fiber and its 15 edge FBGs (paper §2.1; physics §1a–b, §1g)."""

    length: float = 0.30
    """Sensing length (m): 30 cm (physics §0, real polyline 302.5 mm)."""
    n_segments: int = 60
    """Constant-curvature segments of the discretised centreline (5 mm each)."""
    plane_s: tuple[float, ...] = (0.03, 0.09, 0.15, 0.21, 0.27)
    """Arc positions of the 5 sensing planes (m) (physics §1g)."""
    grating_azimuth_deg: tuple[float, float, float] = (180.0, 90.0, 0.0)
    """Nominal azimuths of the left, top and right edge FBGs in the fiber frame (paper §2.1)."""
    azimuth_spread_deg: float = 5.0
    """Per-grating azimuth error (s.d.) from inscription (assumption)."""
    grating_radius_um: float = 2.0
    """Radial offset r_g of the grating voxel from the core axis (physics §1b)."""
    grating_length: float = 1e-3
    """Grating length L (m) (physics §1b: L = 1 mm, FWHM 0.22 nm)."""
    bragg_first_nm: float = 815.0
    bragg_last_nm: float = 868.0
    """First and last nominal Bragg wavelengths; the 15 are spaced evenly, plane by plane."""
    bragg_spread_nm: float = 0.15
    """Per-grating inscription error of the Bragg wavelength (s.d., nm)."""
    reflectivity: float = 0.12
    """Straight-fiber peak reflectivity of a grating (physics §1b: 1–50 %)."""
    reflectivity_spread: float = 0.25
    """Log-normal per-grating spread of the reflectivity."""
    sensitivity_spread: float = 0.2
    """Log-normal per-grating spread of the bend sensitivity (physics §1b: wide prior)."""
    grating_birefringence: float = 1e-4
    """fs-inscription birefringence (physics §1b, Viveiros et al.): splits the Bragg lines."""
    grating_pdr: float = 0.15
    """Polarization-dependent reflectivity: R_slow/R_fast = 1 - grating_pdr (assumption)."""
    n_eff: float = 1.452
    """Effective index of LP01 near 840 nm (silica core, physics §1a)."""


@dataclass(frozen=True)
class SensorConfig:
    """How one physical fiber differs from another (issue 13 item 1; docs/design.md §5 ``sensor``).

    Sensor 0 is the preset's reference fiber: its gratings are drawn from `FiberConfig`'s
    per-grating spreads alone (the fiber the shipped models were trained on). Every other
    sensor is another inscription run around the same design: on top of the per-grating
    spreads it draws the fiber-wide terms below. Setups nest in sensors, sessions in setups.
    """

    bragg_offset_nm: float = 0.8
    """S.d. of the whole Bragg comb's shift of another fiber (nm): phase-mask pitch and
    pre-strain; day-to-day FBG centre changes of 0.5–2 nm are reported (physics §4)."""
    bragg_spread_nm: float = 0.3
    """Extra per-grating Bragg error (s.d., nm) of another fiber's inscription."""
    azimuth_offset_deg: float = 20.0
    """S.d. of the common azimuth error of another fiber's gratings (deg): where the edge
    gratings sit relative to the fiber's material frame."""
    azimuth_spread_deg: float = 5.0
    """Extra per-grating azimuth error (s.d., deg)."""
    reflectivity_spread: float = 0.3
    """Log-normal s.d. of another fiber's overall grating strength."""
    sensitivity_spread: float = 0.3
    """Log-normal s.d. of another fiber's overall mode-field sensitivity (grating radius,
    mode-field diameter; physics §1b: a calibrated parameter with a wide prior)."""
    plane_spread_m: float = 2e-3
    """S.d. of each sensing plane's arc position on another fiber (m): inscription tolerance."""
    bragg_order: str = 'planes'
    """Order of the Bragg comb on another fiber: ``'planes'`` (plane by plane, like sensor 0)
    or ``'shuffled'`` (a random permutation: another manufacturer's layout)."""
    setups_per_sensor: int = 1000
    """Stride of the global setup ids: sensor k owns setup ids ``k * stride ..``, so setup
    and session ids stay unique across sensors (`sessions.global_setup_id`)."""


@dataclass(frozen=True)
class OpticsConfig:
    """Mode field, overlap, Bragg shifts, bend loss, birefringence (physics §1a–e)."""

    core_radius_um: float = 2.3
    """Core radius a of an SM800-like fiber (physics §1a)."""
    na: float = 0.12
    """Numerical aperture (physics §1a, datasheet 0.11–0.13)."""
    mode_shift_um_per_inv_m: float = 1.7e-3
    """Mode-centroid shift per unit curvature at 840 nm (physics §1a, FD solve)."""
    sensitivity_scale: float = 3.0
    """Multiplier on the Gaussian-overlap sensitivity: real edge FBGs exceed it (physics §1b:
    1–10x); 3 gives d ln R / d kappa ~ 1e-2 per 1/m."""
    dc_index: float = 2e-4
    """DC index change of the grating voxel times the straight overlap: shifts the Bragg line
    when the overlap changes (physics §1b, 10–50 pm)."""
    strain_optic: float = 0.78
    """(1 - p_e), strain sensitivity of the Bragg wavelength (physics §1e)."""
    thermo_optic_per_k: float = 7.25e-6
    """alpha + xi (1/K): ~6 pm/K at 830 nm (physics §1e)."""
    stress_factor: float = 1.27
    """R_eff / R from the photo-elastic correction at 830 nm (physics §1a)."""
    cladding_index: float = 1.4525
    """Silica cladding index near 840 nm (Sellmeier, physics §1a)."""
    macrobend_scale: float = 1.0
    """Multiplier on the Marcuse macrobend loss (physics §1c; D. Marcuse, "Curvature loss
    formula for optical fibers", JOSA 66, 216 (1976))."""
    extra_loss_db_per_m: float = 0.8
    """Tunable extra bend loss (transition, microbend, coating) in dB/m at curvature
    ``extra_loss_ref_curv`` and 840 nm (physics §1c: 'model it with a tunable scale'). The
    notes name the mechanisms (physics §1c: PyOFDR issue 57; Harris & Castle, JLT 1986;
    Renner, JLT 1992) but no level for this fiber in its tube: the level is an assumption."""
    extra_loss_ref_curv: float = 20.0
    """Reference curvature (1/m) of the extra loss, which grows as kappa^2: the mismatch loss of
    a mode displaced in proportion to the curvature (physics §1a, §1c; assumption)."""
    extra_loss_lambda_nm: float = 40.0
    """e-folding wavelength (nm) of the extra loss' growth toward long wavelengths, where the
    mode field is wider and every bend loss larger (physics §1c table; assumption)."""
    fiber_radius_um: float = 62.5
    """Fiber (cladding) radius r of the bend birefringence (physics §1d: Ulrich et al.'s r, the
    radius of the 125 um cladding of physics §1a)."""
    bend_birefringence_coeff: float = 0.134
    """|dn_b| = coeff * (r kappa)^2, coeff = (n^3/4)(p11 - p12)(1 + nu) of silica (physics §1d;
    R. Ulrich, S. C. Rashleigh, W. Eickhoff, "Bending-induced birefringence in single-mode
    fibers", Opt. Lett. 5, 273 (1980))."""
    bend_optics_scale: float = 1.0
    """One multiplier on the between-plane optics: the bend loss (the Marcuse term and the
    extra loss) and the bend birefringence together, the part of the forward model that sees
    the curvature between the sensing planes (physics §5, between-plane optics). At the
    default the coefficients above act as cited; larger asks what the spectra would say about
    the shape between the planes were these effects as strong on a real fiber as the seed
    group's preprint argues (physics §0). Not negative."""
    twist_rotation_g: float = 0.15
    """Twist-induced optical activity: rotation g*tau/2 per length (physics §1d)."""
    jones_segment_stride: int = 2
    """Centreline segments per Jones-matrix step (10 mm: beat length >= 16 cm, physics §1d)."""


@dataclass(frozen=True)
class SourceConfig:
    """SLED broadband source (physics §1f)."""

    center_nm: float = 840.0
    fwhm_nm: float = 45.0
    ripple_db: float = 0.1
    """Peak-to-peak spectral ripple (physics §1f: typical 0.1 dB)."""
    ripple_period_nm: float = 2.3
    """Period of the chip's residual Fabry–Perot ripple (assumption)."""
    degree_of_polarization: float = 0.85
    """Strong but not perfect polarization (physics §1f)."""
    power_drift: float = 0.004
    """Relative power random walk over a session (s.d. over 60 s; physics §1f: 0.1–1 %)."""
    center_drift_nm: float = 0.15
    """Centre-wavelength wander of the SLED over a session (s.d. over 60 s, assumption)."""


@dataclass(frozen=True)
class SpectrometerConfig:
    """Low-cost grating spectrometer and detector (physics §1f)."""

    instrument_fwhm_nm: float = 0.8
    """Gaussian instrument function (physics §1f: 0.5–1.2 nm)."""
    peak_counts: float = 30000.0
    """Counts (above dark) of a typical straight-fiber peak at 840 nm: the exposure setting."""
    background_fraction: float = 0.03
    """Connector back-reflection plus stray light, relative to a typical peak, times the source
    spectrum (physics §5 step 7)."""
    electrons_per_count: float = 2.0
    """ADC conversion gain (e-/count) for shot noise."""
    read_noise_e: float = 30.0
    """Read noise (e- rms) (physics §1f: 10–50 e-)."""
    prnu: float = 0.007
    """Pixel fixed-pattern gain non-uniformity (s.d.) (physics §1f: 0.5–1 %)."""
    dark_counts: float = 300.0
    """Dark offset (counts) before the driver's dark subtraction."""
    dark_pattern: float = 20.0
    """Per-pixel dark offset pattern (s.d., counts)."""
    dark_reference_frames: int = 50
    """Frames averaged into the session's dark reference (sets its residual error)."""
    adc_bits: int = 16
    wavelength_jitter_nm: float = 0.002
    """Residual frame-to-frame wavelength jitter (s.d., nm). A fixed-grating CCD spectrometer
    has no moving parts, so its wavelength axis moves with the bench temperature: the
    0.01–0.05 nm calibration jitter of physics §1f is modelled as slow offsets and drift
    (``NuisanceConfig.setup_wavelength_offset_nm`` and the two after it); only this small
    white part changes from frame to frame."""
    pdl: float = 0.2
    """Spectrometer grating s/p efficiency difference at 840 nm (physics §1d: 10–40 %)."""
    pdl_slope_per_nm: float = 0.002
    """Change of that difference per nm (physics §1d: lambda-dependent)."""


@dataclass(frozen=True)
class ShapeConfig:
    """Hand-moved fiber: Bishop curvature fields evolving in time (physics §0, §1g).

    The defaults are the realistic prior: the real recordings' structure between the sensing
    planes (`shapes.REAL_LIKE`, docs/physics.md §1g, checked by ``test_sim_shapes.py``). The
    smooth prior every model through 2026-12-24 was trained on is `shapes.SMOOTH` (preset
    ``smooth``).
    """

    n_control: int = 31
    """Spatial control points of the curvature field along the fiber (Gaussian bumps)."""
    control_width: float = 0.016
    """Width (s.d., m) of each Gaussian bump: sets the curvature correlation length."""
    curvature_rms: float = 2.8
    """Typical curvature per component (1/m) before the log-normal envelope."""
    envelope_sigma: float = 1.0
    """Log-normal amplitude envelope (s.d. of log) giving the real heavy tail (p99/median)."""
    session_scale_sd: float = 0.0
    """S.d. of the log of a per-recording factor on ``curvature_rms``: recordings differ in how
    hard the fiber is bent (a mixture of gentle and vigorous sessions, for training draws).
    0 (every preset) draws no factor, so the presets' recordings do not change."""
    time_constant: float = 0.9
    """Time constant (s) of each of the 3 cascaded low-pass stages driving the coefficients."""
    envelope_time_constant: float = 2.5
    """Time constant (s) of the envelope process."""
    max_curvature: float = 45.0
    """Soft bound (1/m): real fibers bend with R >= ~2.2 cm (physics §0)."""
    burn_in: float = 10.0
    """Seconds simulated and discarded so each session starts in the stationary regime."""


@dataclass(frozen=True)
class MocapConfig:
    """Motion-capture ground truth (physics §1f; paper §2.1)."""

    markers: int = 21
    marker_offset: float = 2.0e-3
    """Marker centre offset from the fiber axis (m), fixed in the fiber frame."""
    noise: float = 0.2e-3
    """Marker position noise per coordinate (m) (physics §1f: 0.1–0.3 mm)."""
    dropout: float = 0.002
    """Probability that a marker is lost in a frame (NaN)."""


@dataclass(frozen=True)
class NuisanceConfig:
    """Two-level nuisances: a setup (lab day) and a session (recording) (issue 2 §2).

    Setup draws are large; session draws perturb the setup mildly. Angles in degrees.
    """

    analyser_angle_deg: float = 180.0
    """Uniform range of the spectrometer polarization-analyser orientation per setup."""
    input_polarization_deg: float = 180.0
    """Uniform range of the lead-fiber/connector polarization rotation per setup."""
    lead_retardance_rad: float = 3.0
    """Range of the lead fiber's fixed retardance per setup (rad at 840 nm)."""
    connector_loss_db: float = 1.0
    """S.d. of the connector loss per setup (dB)."""
    base_twist_deg: float = 15.0
    """S.d. of the fiber's twist in its tube at the base, per setup."""
    twist_rate_deg_per_m: float = 30.0
    """S.d. of the uniform twist rate along the fiber, per setup."""
    back_reflection: float = 0.5
    """Log-normal s.d. of the back-reflection level per setup."""
    session_polarization_deg: float = 3.0
    """S.d. of the session's input-polarization perturbation (Poincaré-sphere angle)."""
    session_twist_deg: float = 1.5
    """S.d. of the session's twist offset."""
    session_temperature_k: float = 1.5
    """S.d. of the session's temperature offset."""
    temperature_drift_k: float = 0.3
    """S.d. of the temperature random walk over 60 s within a session."""
    twist_drift_deg: float = 0.5
    """S.d. of the twist random walk over 60 s within a session."""
    session_gain: float = 0.02
    """S.d. of the session's relative source power."""
    setup_wavelength_offset_nm: float = 0.03
    """S.d. of the spectrometer's wavelength-calibration offset per setup (nm): bench
    temperature of the lab day (physics §1f: calibration jitter 0.01–0.05 nm)."""
    session_wavelength_offset_nm: float = 0.015
    """S.d. of the session's change of that offset (nm): the bench has warmed or cooled."""
    wavelength_drift_nm: float = 0.01
    """S.d. of the wavelength-calibration random walk over 60 s within a session (nm)."""
    session_noise_log_sd: float = 0.0
    """Log-normal s.d. of the session's read-out noise factor (the random part of
    `Spectrometer.read_out` times ``exp(N(0, s.d.))``): a spectrometer unit's read noise and the
    user's integration time or scans to average differ between recordings, which
    benchmarks/bench_noise.py's ``k`` models. 0 (the default): every recording has the
    spectrometer's own noise, and no random number is drawn for it."""


@dataclass(frozen=True)
class SimConfig:
    """The whole twin; `presets.get_preset` returns one of these."""

    name: str = 'paper'
    fiber: FiberConfig = field(default_factory=FiberConfig)
    optics: OpticsConfig = field(default_factory=OpticsConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    spectrometer: SpectrometerConfig = field(default_factory=SpectrometerConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    nuisance: NuisanceConfig = field(default_factory=NuisanceConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    hardware_seed: int = 0
    """Seed of the hardware's own constants (gratings, pixel pattern, SLED ripple, setups):
    the same physical sensors for every data-set seed, so sets simulated with different
    seeds can be combined; sensor k's fiber is drawn from ``(hardware_seed, k)``."""
    start_ns: int = 1_700_000_000_000_000_000
    """ROS time of the first setup's first frame."""


def with_overrides(cfg: SimConfig, **overrides) -> SimConfig:
    """Return ``cfg`` with fields replaced, named ``section__field`` or ``section.field``.

    Top-level fields (``hardware_seed``) are named directly. Unknown names raise
    :class:`~edgefbg_ros.errors.ConfigError` (a ``ValueError``) listing the valid ones.
    """
    sections: dict[str, dict] = {}
    top: dict = {}
    for key, value in overrides.items():
        parts = key.replace('.', '__').split('__')
        if len(parts) == 1:
            if parts[0] not in {f.name for f in dataclasses.fields(cfg)}:
                raise ConfigError(f'unknown simulator setting {key!r}')
            top[parts[0]] = value
            continue
        if len(parts) != 2 or not hasattr(cfg, parts[0]):
            raise ConfigError(f'unknown simulator setting {key!r}')
        sub = getattr(cfg, parts[0])
        names = {f.name for f in dataclasses.fields(sub)}
        if parts[1] not in names:
            raise ConfigError(
                f'unknown simulator setting {key!r}; {parts[0]} has: {", ".join(sorted(names))}')
        sections.setdefault(parts[0], {})[parts[1]] = value
    for sec, vals in sections.items():
        top[sec] = dataclasses.replace(getattr(cfg, sec), **vals)
    return dataclasses.replace(cfg, **top)


def to_dict(cfg: SimConfig) -> dict:
    """Plain-dict form of a configuration, for the data set's ``meta`` JSON."""
    return dataclasses.asdict(cfg)
