"""SLED source and low-cost spectrometer: line powers to raw counts (physics §1f, §5 7–8).

Each grating's reflection line (Erdogan uniform-grating spectrum, physics §1b) is narrower
than a bin, so the detected peak is essentially the Gaussian instrument function. The line
profile convolved with it is computed once on a fine grid; per frame the lines are placed by
a second-order Taylor expansion in their (sub-bin, < 0.3 nm) wavelength shift, which turns
the whole spectrum into one matrix product ``[T, 45] @ [45, 125]``.
"""

from __future__ import annotations

import copy

import numpy as np

from ..contract import wavelength_grid
from .optics import Gratings
from .twin_config import SimConfig

FINE_STEP_NM = 0.005
FINE_HALF_NM = 8.0


def erdogan_reflectivity(detune_nm: np.ndarray, q: float, length: float, lam_nm: float,
                         n_eff: float) -> np.ndarray:
    """Uniform-grating reflectivity R(lambda) (Erdogan 1997, physics §1b), q = kappa_ac L."""
    lam = lam_nm * 1e-9
    sigma = 2 * np.pi * n_eff * (1.0 / (lam + detune_nm * 1e-9) - 1.0 / lam)
    kac = q / length
    gamma = np.sqrt(kac**2 - sigma.astype(complex) ** 2)
    num = np.sinh(gamma * length) ** 2
    den = np.cosh(gamma * length) ** 2 - sigma**2 / kac**2
    return np.real(num / den)


class Spectrometer:
    """Source and spectrometer of one physical instrument (pixel pattern, SLED ripple)."""

    def __init__(self, cfg: SimConfig, gr: Gratings, rng: np.random.Generator):
        self.cfg = cfg
        spec, src, fib = cfg.spectrometer, cfg.source, cfg.fiber
        self.wl = wavelength_grid().astype(float)
        x = np.arange(-FINE_HALF_NM, FINE_HALF_NM + FINE_STEP_NM / 2, FINE_STEP_NM)
        q_ref = np.arctanh(np.sqrt(fib.reflectivity))
        line = erdogan_reflectivity(x, q_ref, fib.grating_length, 840.0, fib.n_eff)
        sig = spec.instrument_fwhm_nm / (2 * np.sqrt(2 * np.log(2)))
        kern = np.exp(-0.5 * (x / sig) ** 2)
        prof = np.convolve(line, kern / kern.sum(), mode='same')
        prof /= prof.max()
        d1 = np.gradient(prof, FINE_STEP_NM)
        self._profile = (x, prof, d1, np.gradient(d1, FINE_STEP_NM))
        self.line_ref = np.tanh(q_ref) ** 2 * np.sqrt(q_ref**2 + np.pi**2)
        self._set_gratings(gr)
        self.prnu = 1 + rng.normal(0, spec.prnu, len(self.wl))
        self.dark = spec.dark_counts + rng.normal(0, spec.dark_pattern, len(self.wl))
        self.ripple_phase = rng.uniform(0, 2 * np.pi)
        self.ripple_amp = (10 ** (src.ripple_db / 10) - 1) / 2
        self.ripple_blur = np.exp(-0.5 * (2 * np.pi * sig / src.ripple_period_nm) ** 2)
        pdl = spec.pdl
        self.pol_ref = 0.5 * (2 - pdl) * 0.5 * (2 - fib.grating_pdr)
        self.full_scale = 2**spec.adc_bits - 1

    def _set_gratings(self, gr: Gratings) -> None:
        """The line shapes at ``gr``'s Bragg wavelengths and its strengths (the fiber's part)."""
        x, prof, d1, d2 = self._profile
        off = self.wl[None, :] - gr.bragg_nm[:, None]
        f0 = np.interp(off, x, prof, left=0, right=0)
        f1 = -np.interp(off, x, d1, left=0, right=0)
        f2 = 0.5 * np.interp(off, x, d2, left=0, right=0)
        self.gr = gr
        self.basis = np.concatenate([f0, f1, f2], axis=0)
        q0 = np.arctanh(np.sqrt(gr.reflectivity))
        self.line0 = np.tanh(q0) ** 2 * np.sqrt(q0**2 + np.pi**2) / self.line_ref

    def with_gratings(self, gr: Gratings) -> Spectrometer:
        """The same instrument (pixel pattern, dark, source ripple) reading fiber ``gr``."""
        other = copy.copy(self)
        other._set_gratings(gr)
        return other

    def source(self, lam_nm: np.ndarray, center_shift_nm: np.ndarray, blur: float = 1.0):
        """SLED spectrum relative to its nominal peak: Gaussian with ripple (physics §1f)."""
        src = self.cfg.source
        c = src.center_nm + center_shift_nm
        env = np.exp(-4 * np.log(2) * ((lam_nm - c) / src.fwhm_nm) ** 2)
        ripple = 1 + blur * self.ripple_amp * np.sin(
            2 * np.pi * lam_nm / src.ripple_period_nm + self.ripple_phase)
        return env * ripple

    def expected_counts(self, power: np.ndarray, shift_nm: np.ndarray, drift: np.ndarray,
                        gain: float, back_reflection: float) -> np.ndarray:
        """Noise-free counts above dark ``[T, 125]`` from relative line powers and shifts.

        ``drift`` columns 2 and 3 are the relative source power and SLED centre shift (nm).
        """
        spec = self.cfg.spectrometer
        centre = drift[:, 3:4]
        level = spec.peak_counts * gain * (1 + drift[:, 2:3])
        amp = (level * power * self.line0 / self.pol_ref
               * self.source(self.gr.bragg_nm[None, :], centre))
        coeff = np.concatenate([amp, amp * shift_nm, amp * shift_nm**2], axis=1)
        lines = coeff @ self.basis
        bg = (level * spec.background_fraction * back_reflection
              * self.source(self.wl[None, :], centre, self.ripple_blur))
        return (lines + bg) * self.prnu

    def read_out(self, expected: np.ndarray, rng: np.random.Generator,
                 dark_ref: np.ndarray, noise_scale: float = 1.0) -> np.ndarray:
        """Shot and read noise, dark offset, ADC rounding and saturation, dark subtraction.

        ``noise_scale`` multiplies the shot and read noise (a session's
        `sessions.Session.noise_scale`); the dark reference's error is its own measurement's.
        """
        spec = self.cfg.spectrometer
        e = spec.electrons_per_count
        sd = noise_scale * np.sqrt(np.maximum(expected, 0) / e + (spec.read_noise_e / e) ** 2)
        raw = expected + self.dark + sd * rng.standard_normal(expected.shape)
        adc = np.clip(np.rint(raw), 0, self.full_scale)
        return (adc - dark_ref).astype(np.float32)

    def dark_reference(self, rng: np.random.Generator) -> np.ndarray:
        """The session's dark frame as the driver measures it (averaged dark exposures)."""
        spec = self.cfg.spectrometer
        n = spec.dark_reference_frames
        noise = spec.read_noise_e / spec.electrons_per_count / np.sqrt(n)
        return self.dark + rng.normal(0, noise, len(self.wl))
