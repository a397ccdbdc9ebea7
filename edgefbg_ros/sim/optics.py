"""Fiber optics of the edge-FBG sensor: from curvature to per-grating line power and position.

Implements physics §5 steps 1–6: mode-field displacement linear in curvature (§1a), overlap
reflectivity of eccentric gratings (§1b), strain/temperature/DC Bragg shifts (§1e, §1b),
Marcuse macrobend loss plus a tunable extra loss applied round trip to gratings beyond the
bend (§1c), and bend/twist birefringence through a Jones-matrix chain with a partly
polarized source and a polarization-dependent spectrometer (§1d). The bend loss (both terms)
and the bend birefringence share one multiplier, ``OpticsConfig.bend_optics_scale``: the
between-plane optics, the only part of the forward model that sees the curvature between the
sensing planes. Both act along every segment that light crosses on its way to a grating and
back; nothing returns from beyond the last grating, whose end is terminated (physics §5,
between-plane optics). All functions are vectorized over frames ``T``; the 15 gratings are
the last axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special

from edgefbg_ros.errors import ConfigError

from .twin_config import FiberConfig, OpticsConfig, SensorConfig, SimConfig

DB = 10.0 / np.log(10.0)
"""dB per neper of power."""


@dataclass(frozen=True)
class Gratings:
    """The 15 edge FBGs of one physical sensor (drawn once per sensor, `draw_gratings`)."""

    plane: np.ndarray
    """Sensing plane (0..4) of each grating."""
    azimuth: np.ndarray
    """Azimuth (rad) in the fiber's material frame."""
    bragg_nm: np.ndarray
    """Straight, reference-temperature Bragg wavelength (nm)."""
    reflectivity: np.ndarray
    """Straight-fiber peak reflectivity."""
    sensitivity: np.ndarray
    """Per-grating multiplier on the overlap sensitivity."""
    plane_segment: np.ndarray
    """Index of the centreline segment holding each plane (5,)."""
    plane_s: np.ndarray
    """Arc position of each sensing plane (m) (5,)."""


def _plane_segments(fiber: FiberConfig, plane_s: np.ndarray) -> np.ndarray:
    ds = fiber.length / fiber.n_segments
    return np.minimum((plane_s / ds).astype(int), fiber.n_segments - 1)


def draw_gratings(fiber: FiberConfig, rng: np.random.Generator,
                  sensor: SensorConfig | None = None) -> Gratings:
    """Draw the inscription spread of one sensor (physics §1b: wide per-grating priors).

    ``sensor`` (for every fiber but the reference one) adds the fiber-wide draws of
    `SensorConfig` after the per-grating ones, from the same generator.
    """
    planes = len(fiber.plane_s)
    per = len(fiber.grating_azimuth_deg)
    n = planes * per
    az_deg = (np.tile(fiber.grating_azimuth_deg, planes)
              + rng.normal(0.0, fiber.azimuth_spread_deg, n))
    bragg = (np.linspace(fiber.bragg_first_nm, fiber.bragg_last_nm, n)
             + rng.normal(0.0, fiber.bragg_spread_nm, n))
    refl = fiber.reflectivity * rng.lognormal(0.0, fiber.reflectivity_spread, n)
    sens = rng.lognormal(0.0, fiber.sensitivity_spread, n)
    plane_s = np.asarray(fiber.plane_s, float)
    if sensor is not None:
        if sensor.bragg_order == 'shuffled':
            bragg = bragg[rng.permutation(n)]
        elif sensor.bragg_order != 'planes':
            raise ConfigError(f"sensor.bragg_order must be 'planes' or 'shuffled', got "
                              f'{sensor.bragg_order!r}')
        bragg = (bragg + rng.normal(0.0, sensor.bragg_offset_nm)
                 + rng.normal(0.0, sensor.bragg_spread_nm, n))
        az_deg = (az_deg + rng.normal(0.0, sensor.azimuth_offset_deg)
                  + rng.normal(0.0, sensor.azimuth_spread_deg, n))
        refl = refl * rng.lognormal(0.0, sensor.reflectivity_spread)
        sens = sens * rng.lognormal(0.0, sensor.sensitivity_spread)
        plane_s = np.sort(plane_s + rng.normal(0.0, sensor.plane_spread_m, planes))
        plane_s = np.clip(plane_s, 0.02 * fiber.length, 0.98 * fiber.length)
    refl = np.clip(refl, 1e-3, 0.6)
    return Gratings(np.repeat(np.arange(planes), per), np.deg2rad(az_deg), bragg, refl, sens,
                    _plane_segments(fiber, plane_s), plane_s)


def mode_field_radius_um(opt: OpticsConfig, lam_nm):
    """1/e field radius w (um) of LP01 from the Marcuse fit (physics §1a)."""
    v = 2 * np.pi * opt.core_radius_um * opt.na / (np.asarray(lam_nm) * 1e-3)
    return opt.core_radius_um * (0.65 + 1.619 * v**-1.5 + 2.879 * v**-6)


def mode_shift_coeff_um(opt: OpticsConfig, lam_nm):
    """Mode-centroid shift per unit curvature (um per 1/m), scaling as w^4/lambda^2 (§1a)."""
    w = mode_field_radius_um(opt, lam_nm)
    w0 = mode_field_radius_um(opt, 840.0)
    return opt.mode_shift_um_per_inv_m * (w / w0) ** 4 * (840.0 / np.asarray(lam_nm)) ** 2


def marcuse_alpha(opt: OpticsConfig, lam_nm, kappa):
    """Marcuse LP01 macrobend power attenuation (1/m) with R_eff = stress_factor R (§1c)."""
    lam = np.asarray(lam_nm, float) * 1e-9
    a = opt.core_radius_um * 1e-6
    k0 = 2 * np.pi / lam
    v = k0 * a * opt.na
    w = 1.1428 * v - 0.996
    u = np.sqrt(np.maximum(v**2 - w**2, 1e-9))
    n1 = np.sqrt(opt.cladding_index**2 + opt.na**2)
    beta = np.sqrt((k0 * n1) ** 2 - (u / a) ** 2)
    gamma = w / a
    kt = u / a
    r_eff = opt.stress_factor / np.maximum(np.asarray(kappa, float), 1e-9)
    return (np.sqrt(np.pi) * kt**2 * np.exp(-2 * gamma**3 * r_eff / (3 * beta**2))
            / (2 * gamma**1.5 * v**2 * np.sqrt(r_eff) * special.k1(w) ** 2))


def bend_alpha(opt: OpticsConfig, lam_nm, kappa):
    """Total bend attenuation (1/m): Marcuse term plus the tunable extra loss (§1c).

    Both times ``opt.bend_optics_scale``.
    """
    kappa = np.asarray(kappa, float)
    extra = (opt.extra_loss_db_per_m / DB * (kappa / opt.extra_loss_ref_curv) ** 2
             * np.exp((np.asarray(lam_nm) - 840.0) / opt.extra_loss_lambda_nm))
    return opt.bend_optics_scale * (opt.macrobend_scale * marcuse_alpha(opt, lam_nm, kappa)
                                    + extra)


class BendLossTable:
    """Bend attenuation per grating wavelength, split for speed into its two terms.

    The extra loss is separable, alpha = c kappa^2 g(lambda), so its integral is one cumulative
    sum of kappa^2. The Marcuse term is tabulated on a curvature grid and evaluated only for
    the rare segments where it is not negligible (R below ~2.5 cm, physics §1c table). Both
    terms carry ``opt.bend_optics_scale`` (`bend_alpha`), which must not be negative.
    """

    def __init__(self, opt: OpticsConfig, bragg_nm: np.ndarray, kappa_max: float = 150.0,
                 step: float = 0.25, negligible: float = 1e-6):
        scale = opt.bend_optics_scale
        if not scale >= 0:
            raise ConfigError(f'optics.bend_optics_scale must be >= 0, got {scale!r}')
        self.step = step
        grid = np.arange(0.0, kappa_max + step, step)
        self.table = (scale * opt.macrobend_scale * marcuse_alpha(opt, bragg_nm[:, None],
                                                                  grid[None, :])).T
        self.n = len(grid)
        above = np.flatnonzero(self.table.max(axis=1) > negligible)
        self.kappa_floor = grid[above[0]] if len(above) else np.inf
        self.extra = scale * (opt.extra_loss_db_per_m / DB / opt.extra_loss_ref_curv**2
                              * np.exp((bragg_nm - 840.0) / opt.extra_loss_lambda_nm))

    def marcuse(self, kappa: np.ndarray) -> np.ndarray:
        """Marcuse attenuation ``[..., 15]`` (1/m) for curvature magnitudes ``kappa [...]``."""
        pos = np.clip(kappa / self.step, 0, self.n - 1.001)
        i = pos.astype(np.int64)
        f = (pos - i)[..., None]
        return self.table[i] * (1 - f) + self.table[i + 1] * f


def round_trip_loss(kappa_mag: np.ndarray, fiber: FiberConfig, gr: Gratings,
                    table: BendLossTable) -> np.ndarray:
    """Round-trip amplitude factor ``[T, 15]`` exp(-2 int_0^{s_j} alpha ds) of each grating.

    Only segments between the source and a grating attenuate it (physics §5 step 5).
    """
    ds = fiber.length / fiber.n_segments
    seg = gr.plane_segment[gr.plane]
    k = kappa_mag[:, : seg.max()]
    cum2 = np.concatenate([np.zeros_like(k[:, :1]), np.cumsum(k * k, axis=1)], axis=1)
    integral = cum2[:, seg] * table.extra * ds
    t, m = np.nonzero(k >= table.kappa_floor)
    if len(t):
        vals = table.marcuse(k[t, m]) * (m[:, None] < seg[None, :]) * ds
        np.add.at(integral, t, vals)
    return np.exp(-2.0 * integral)


def plane_curvature(kappa: np.ndarray, gr: Gratings, twist_rad: np.ndarray) -> np.ndarray:
    """Curvature vectors ``[T, 5, 2]`` at the planes in the fiber's material frame.

    The Bishop-frame vector is averaged over the plane's segment and its neighbour (the 1 mm
    grating sits at a segment boundary) and rotated by the fiber's twist ``twist_rad [T, 5]``
    in its tube (physics §1e, §5 step 1).
    """
    seg = gr.plane_segment
    k = 0.5 * (kappa[:, seg] + kappa[:, np.maximum(seg - 1, 0)])
    c, s = np.cos(twist_rad), np.sin(twist_rad)
    return np.stack([c * k[..., 0] + s * k[..., 1], -s * k[..., 0] + c * k[..., 1]], axis=-1)


def grating_response(cfg: SimConfig, gr: Gratings, kappa_mat: np.ndarray,
                     temperature_k: np.ndarray):
    """Relative line power and Bragg shift of every grating from the local curvature.

    Returns ``(power [T, 15], shift_nm [T, 15])``: power relative to the straight fiber from
    the Gaussian overlap of the displaced mode (§1a–b; R = tanh^2(q), q ∝ overlap, integrated
    over the line), shift from strain, temperature and the DC self-coupling (§1e, §1b).
    """
    opt, fib = cfg.optics, cfg.fiber
    lam = gr.bragg_nm
    w = mode_field_radius_um(opt, lam)
    k = kappa_mat[:, gr.plane]
    d = -opt.sensitivity_scale * mode_shift_coeff_um(opt, lam)[None, :, None] * k
    g = fib.grating_radius_um * np.stack([np.cos(gr.azimuth), np.sin(gr.azimuth)], -1)
    lin = np.sum(g * d, axis=-1) * gr.sensitivity
    quad = np.sum(d * d, axis=-1)
    log_eta = (4.0 * lin - 2.0 * quad) / w**2
    eta = np.exp(log_eta)
    q0 = np.arctanh(np.sqrt(gr.reflectivity))
    q = q0 * eta
    line = np.tanh(q) ** 2 * np.sqrt(q**2 + np.pi**2)
    line0 = np.tanh(q0) ** 2 * np.sqrt(q0**2 + np.pi**2)
    strain = -np.sum(g * k, axis=-1) * 1e-6
    shift = lam * (opt.strain_optic * strain + opt.thermo_optic_per_k * temperature_k[:, None]
                   + opt.dc_index * (eta - 1.0) / fib.n_eff)
    return line / line0, shift


def _su2_retarder(gamma: np.ndarray, axis: np.ndarray):
    """(a, b) of the SU(2) linear retarder with retardance ``gamma`` along ``axis`` (rad)."""
    h = 0.5 * gamma
    sh = np.sin(h)
    return np.cos(h) - 1j * sh * np.cos(2 * axis), -1j * sh * np.sin(2 * axis)


def _su2_mul(a1, b1, a2, b2):
    """Product U1 U2 of U = [[a, -b*], [b, a*]]."""
    return a1 * a2 - np.conj(b1) * b2, b1 * a2 + np.conj(a1) * b2


def _su2_matrix(a, b):
    return np.stack([np.stack([a, -np.conj(b)], -1), np.stack([b, np.conj(a)], -1)], -2)


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def fiber_jones(cfg: SimConfig, gr: Gratings, kappa: np.ndarray, twist_rate: float):
    """Forward Jones matrices (a, b) ``[T, 15]`` from the base to each grating at its line.

    Each step of ``jones_segment_stride`` segments is a linear retarder of bend
    birefringence |dn| = coeff (r kappa)^2 (times ``bend_optics_scale``) with its axis along
    the local bend direction, preceded by the twist's optical rotation g tau ds / 2; all in
    the Bishop frame, which is the frame in which polarization is parallel-transported along
    a bent fiber (§1d).
    """
    opt, fib = cfg.optics, cfg.fiber
    stride = opt.jones_segment_stride
    ds = fib.length / fib.n_segments * stride
    last = int(gr.plane_segment.max())
    n_steps = last // stride
    t = kappa.shape[0]
    k = kappa[:, : n_steps * stride].reshape(t, n_steps, stride, 2).mean(axis=2)
    mag2 = np.sum(k * k, axis=-1)
    axis = np.arctan2(k[..., 1], k[..., 0])
    dn = (opt.bend_birefringence_coeff * opt.bend_optics_scale * mag2
          * (opt.fiber_radius_um * 1e-6) ** 2).astype(np.float32)
    axis = axis.astype(np.float32)
    inv_lam = (2 * np.pi / (gr.bragg_nm * 1e-9)).astype(np.float32)
    rot = 0.5 * opt.twist_rotation_g * twist_rate * ds
    ra, rb = np.complex64(np.cos(rot)), np.complex64(np.sin(rot))
    a = np.ones((t, len(gr.bragg_nm)), np.complex64)
    b = np.zeros_like(a)
    out_a, out_b = np.empty_like(a), np.empty_like(b)
    step_of_grating = gr.plane_segment[gr.plane] // stride
    for i in range(n_steps + 1):
        hit = step_of_grating == i
        out_a[:, hit], out_b[:, hit] = a[:, hit], b[:, hit]
        if i == n_steps:
            break
        sa, sb = _su2_retarder((dn[:, i] * np.float32(ds))[:, None] * inv_lam, axis[:, i, None])
        sa, sb = _su2_mul(sa, sb, ra, rb)
        a, b = _su2_mul(sa, sb, a, b)
    return out_a, out_b


def polarization_factor(cfg: SimConfig, gr: Gratings, fa, fb, lead, analyser_angle: float,
                        grating_twist: np.ndarray) -> np.ndarray:
    """Detected fraction ``[T, 15]`` of each line after the polarization-dependent chain.

    ``E_det = A W^T G W E_src`` with W = F U0 (fiber after the lead/connector U0), G the
    grating's birefringent reflection (axes radial/tangential at its azimuth plus the local
    twist), A the spectrometer's analyser, and a partly polarized source (degree p):
    power = (1 - p)/2 ||K||_F^2 + p |K e_x|^2 (§1d; physics §5 step 6).
    """
    la, lb = lead
    wa, wb = _su2_mul(fa, fb, la, lb)
    w = _su2_matrix(wa, wb)
    axis = gr.azimuth[None, :] + grating_twist
    amp = np.sqrt(1.0 - cfg.fiber.grating_pdr)
    r = _rot(axis)
    g = r @ (np.array([1.0, amp])[:, None] * np.swapaxes(r, -1, -2))
    spec = cfg.spectrometer
    pdl = np.clip(spec.pdl + spec.pdl_slope_per_nm * (gr.bragg_nm - 840.0), 0.0, 0.95)
    ra = _rot(np.full(len(gr.bragg_nm), analyser_angle))
    ana = ra @ (np.stack([np.ones_like(pdl), np.sqrt(1 - pdl)], -1)[..., None]
                * np.swapaxes(ra, -1, -2))
    kmat = ana @ np.swapaxes(w, -1, -2) @ g @ w
    p = cfg.source.degree_of_polarization
    frob = np.sum(np.abs(kmat) ** 2, axis=(-1, -2))
    pol = np.sum(np.abs(kmat[..., :, 0]) ** 2, axis=-1)
    return 0.5 * (1 - p) * frob + p * pol
