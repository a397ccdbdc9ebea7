"""References for shape estimators on the twin: what reading the 5 planes, well or noisily, gives.

**Reference only: everything here reads the twin's truth** (the curvature field behind every
frame, its drifts, its forward model and its constants), which nothing downstream of the
simulator may (docs/design.md §5). A reference says what one well-defined estimator reaches
with information a real estimator does not have; it is not a bound unless it is one, and the
only bound here is the Cramér–Rao covariance of the plane curvatures for an unbiased
estimator of them (`window_estimates`, `bump_crb`). Shapes are scored through the same
exact-arc Bishop integration the twin uses (docs/physics.md §1g); the spectra's noise is the
read-out model of docs/physics.md §1f; the forward model is docs/physics.md §5.

Three pieces, shared by ``benchmarks/bench_references.py`` and
``benchmarks/bench_spectral_limit.py``:

- **Plane oracles**: maps from the 10 plane curvatures (5 planes x 2 Bishop components, as
  the twin reports them, `Twin.planes_of`) to the whole field at the integration knots (the
  60 segment midpoints). ``spline``: the natural cubic spline through the planes
  (`shapes.spline_curvature`, the plane oracle of issue 15), which knows nothing of the shapes
  between the planes. ``prior-aware linear``: ridge regression from the 10 values to the
  field, and ``prior-aware nonlinear``: the linear map plus a nonlinear regression of its
  residual (`fit_plane_maps`); both fitted on the **training truth only** (the fields of
  recordings with other seeds than any scored one, `training_fields`), so they carry the
  twin's shape prior, which a trained model can learn, and nothing of the scored recordings.
- **The Cramér–Rao covariance of the planes from W spectra** (`Fisher`, `window_estimates`):
  the Jacobian of the noise-free counts by central differences at the true state, the noise
  of each bin from the read-out model (`Spectrometer.read_out`), the drifts estimated beside
  the planes (the setup's constants known: a calibrated setup). As in
  ``bench_spectral_limit``, the planes are perturbed by a spline about the true field, so the
  estimator reading them is credited with the true shape between them; the oracles fed its
  planes then replace that shape by their own.
- **The Cramér–Rao covariance of a between-plane bump** (`between_plane_bumps`, `bump_crb`),
  beside the prior's spread of the same bump (`bump_prior_rms`): whether the spectra, and not
  only the prior, say anything about the shape between the planes.

**How the shape's motion across a window of W spectra is accounted for.** The estimate is of
the causal end (the newest frame, which every model is scored at). Within the window the
estimator assumes a motion model of the plane curvatures, order 0 (the shape held: one
value for the window) or order 1 (constant velocity: the end value and a rate), the drifts
held; it is the efficient (Gauss-Newton, generalized least squares) estimator of that model,
linearized at each frame's true state. Its error is then exact to first order: the model's
information-weighted fit to the true plane trajectory (the *motion term*: for order 0 the
lag of an average, for order 1 the curvature of the path), plus Gaussian noise of the
model's Cramér–Rao covariance (the inverse of the window's Fisher information). The
information is each frame's own (its Jacobian at its true state, on a grid of frames,
nearest used between), so it is not W times one frame's; and the dark reference's error,
common to every frame of a recording, is kept as common (it does not average down with W).
Per-frame wavelength jitter is treated as known, as ``bench_spectral_limit`` treats it (its
Jacobian is the wavelength-calibration drift's, which is estimated). The static alternative,
W times one frame's information and no motion, is the information the window would carry if
the shape stood still (``static=True``): an upper reference, not an estimator of a moving
shape.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.kernel_ridge import KernelRidge
from sklearn.linear_model import Ridge
from sklearn.preprocessing import PolynomialFeatures

from edgefbg_ros.sim.optics import _su2_mul
from edgefbg_ros.sim.sessions import Session
from edgefbg_ros.sim.shapes import markers_from_kappa, spline_curvature
from edgefbg_ros.sim.twin import SessionStream, State, Twin

RATE_HZ = 100.0
"""Frame rate of the twin's recordings (Hz), as every benchmark simulates them."""
KAPPA_STEP = 0.02
"""Central-difference step of a plane curvature or a bump amplitude (1/m)."""
DRIFT_STEPS = np.array([0.02, 1e-3, 1e-3, 5e-3, 5e-4])
"""Central-difference steps of the drifts (`sessions.Drifts`): K, rad, relative power, nm,
nm."""
N_DRIFTS = len(DRIFT_STEPS)
CONSTANT_STEPS = (('lead polarization x', 1e-3), ('lead polarization y', 1e-3),
                  ('lead polarization z', 1e-3), ('analyser_angle', 1e-3),
                  ('twist_rate', 1e-3), ('back_reflection', 1e-3))
"""The session's and setup's constants that `Fisher` can estimate beside the planes, and their
steps (rad, rad, rad, rad, rad/m, relative level)."""
CHUNK = 40
"""Frames per call of the forward model (each call evaluates ~30 perturbed states)."""
TRAIN_SEED = 6000
"""Seed of the training recordings (the shipped lineage's training stream seed; no scored
column uses it)."""


# -- the Fisher information of the spectra -------------------------------------------------------

def plane_basis(twin: Twin) -> tuple[np.ndarray, np.ndarray]:
    """Unit plane-curvature perturbations ``[10, M, 2]`` and their map onto the planes.

    Each perturbation is a natural spline through the planes, so the bend loss and the
    polarization of the whole fiber follow it; the matrix maps each onto the planes as the
    twin reads them (`Twin.planes_of`), ``[10, 10]``.
    """
    cfg, gr = twin.cfg, twin.gratings
    n = len(gr.plane_s)
    unit = np.eye(2 * n).reshape(2 * n, n, 2)
    fields = spline_curvature(unit, gr.plane_s, cfg.fiber)
    return fields, np.stack([twin.planes_of(f[None])[0].ravel() for f in fields], axis=1)


def noise_parts(twin: Twin, expected: np.ndarray, noise_scale: float = 1.0,
                session_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Variance (counts^2) of each bin of a dark-subtracted spectrum, by its two parts.

    The read-out model (`Spectrometer.read_out`, docs/physics.md §1f): the part independent
    between frames (shot and read noise, ADC rounding; infinite where the ADC saturates, as a
    saturated bin carries nothing) and the part common to a recording's frames (the dark
    reference's error, ``[125]``). ``noise_scale``: all of it scaled about the noise-free
    counts, as ``bench_noise``'s k; ``session_scale``: a session's factor on the shot and read
    noise (`sessions.Session.noise_scale`).
    """
    spec, sp = twin.cfg.spectrometer, twin.spectrometer
    e = spec.electrons_per_count
    read = (spec.read_noise_e / e) ** 2
    k2 = noise_scale ** 2
    independent = k2 * (session_scale ** 2 * (np.maximum(expected, 0) / e + read) + 1 / 12)
    independent = np.where(expected + sp.dark >= sp.full_scale, np.inf, independent)
    return independent, np.full(expected.shape[-1], k2 * read / spec.dark_reference_frames)


def noise_variance(twin: Twin, expected: np.ndarray) -> np.ndarray:
    """Variance (counts^2) of each bin of one spectrum: both parts of `noise_parts`."""
    independent, common = noise_parts(twin, expected)
    return independent + common


def _lead_turned(session: Session, axis: int, angle: float) -> Session:
    """``session`` with its lead's polarization turned by ``angle`` about a Poincaré axis.

    The axes of `sessions._random_su2`'s parametrization.
    """
    n = np.eye(3)[axis]
    h = 0.5 * angle
    pa, pb = np.cos(h) - 1j * np.sin(h) * n[0], np.sin(h) * (n[2] - 1j * n[1])
    return dataclasses.replace(session, lead=_su2_mul(*session.lead, pa, pb))


def _setup_changed(session: Session, field: str, step: float) -> Session:
    setup = session.setup
    return dataclasses.replace(session, setup=dataclasses.replace(
        setup, **{field: getattr(setup, field) + step}))


def _constant_variants(session: Session):
    for j, (name, step) in enumerate(CONSTANT_STEPS):
        if name.startswith('lead'):
            yield _lead_turned(session, j, step), _lead_turned(session, j, -step), step
        else:
            yield _setup_changed(session, name, step), _setup_changed(session, name, -step), step


def jacobian(twin: Twin, session: Session, state: State, fields: np.ndarray,
             constants: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian ``[T, P, 125]`` of each frame's noise-free counts, and the counts ``[T, 125]``.

    Parameters: the amplitudes of ``fields`` (curvature perturbations ``[F, M, 2]``, 1/m per
    unit), the 5 drifts, then with ``constants`` those of ``CONSTANT_STEPS``; central
    differences at the true state (docs/physics.md §5's forward model).
    """
    kappa, drift, jitter = state.kappa, state.drift, state.wl_jitter
    t, p = len(kappa), len(fields)
    k_list, d_list = [], []
    for j in range(p):
        for sign in (1.0, -1.0):
            k_list.append(kappa + sign * KAPPA_STEP * fields[j])
            d_list.append(drift)
    for j in range(N_DRIFTS):
        for sign in (1.0, -1.0):
            d = drift.copy()
            d[:, j] += sign * DRIFT_STEPS[j]
            k_list.append(kappa)
            d_list.append(d)
    v = len(k_list)
    out = twin.expected_spectra(np.concatenate(k_list), session, np.concatenate(d_list),
                                np.tile(jitter, v)).reshape(v // 2, 2, t, -1)
    steps = np.r_[np.full(p, KAPPA_STEP), DRIFT_STEPS]
    jac = (out[:, 0] - out[:, 1]) / (2 * steps[:, None, None])
    if constants:
        extra = [(twin.expected_spectra(kappa, plus, drift, jitter)
                  - twin.expected_spectra(kappa, minus, drift, jitter)) / (2 * step)
                 for plus, minus, step in _constant_variants(session)]
        jac = np.concatenate([jac, np.stack(extra)])
    expected = twin.expected_spectra(kappa, session, drift, jitter)
    return np.swapaxes(jac, 0, 1), expected


def fisher(twin: Twin, session: Session, state: State, fields: np.ndarray) -> np.ndarray:
    """Fisher information ``[T, P, P]`` of one frame each: `jacobian`, constants included."""
    jac, expected = jacobian(twin, session, state, fields, constants=True)
    w = 1.0 / noise_variance(twin, expected)
    return np.einsum('tpb,tb,tqb->tpq', jac, w, jac)


def draw_gaussian(cov: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One zero-mean draw ``[N, P]`` of each covariance ``[N, P, P]``.

    The standard normals times the covariance's symmetric square root, from its eigenvectors,
    so a near-singular one draws along what it allows, and the draw moves continuously with
    the covariance (unlike one taken in the eigenvectors' own coordinates, whose signs and
    order are arbitrary): the same generator gives nearly the same noise to nearly equal
    covariances, so twins that differ a little are compared on common random numbers
    (``bench_references``' between-plane optics).
    """
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    vals, vecs = np.linalg.eigh(cov)
    z = rng.standard_normal(vals.shape)
    return np.einsum('nij,nj->ni', vecs, np.sqrt(np.clip(vals, 0, None))
                     * np.einsum('nji,nj->ni', vecs, z))


# -- the planes an efficient estimator reads from a window of spectra ---------------------------

@dataclass
class WindowPlan:
    """Which frames carry the Jacobian (``grid``), and which grid frame stands for each frame."""

    ends: np.ndarray
    grid: np.ndarray
    nearest: np.ndarray
    """Index into ``grid`` of the frame nearest to each frame of the recording."""

    @classmethod
    def make(cls, n_frames: int, ends: np.ndarray, window: int, step: int) -> WindowPlan:
        """Windows of ``window`` frames ending at ``ends``; the Jacobian every ``step`` frames.

        Every end carries its own.
        """
        ends = np.asarray(ends, int)
        if ends.min() < window - 1 or ends.max() >= n_frames:
            raise ValueError(f'windows of {window} frames need ends in [{window - 1}, '
                             f'{n_frames - 1}]')
        used = np.zeros(n_frames, bool)
        for k in range(window):
            used[ends - k] = True
        frames = np.flatnonzero(used)
        grid = np.unique(np.r_[frames[frames % max(1, step) == 0], ends])
        pos = np.clip(np.searchsorted(grid, np.arange(n_frames)), 1, len(grid) - 1)
        left = np.arange(n_frames) - grid[pos - 1] <= grid[pos] - np.arange(n_frames)
        nearest = np.where(left, pos - 1, pos) if len(grid) > 1 else np.zeros(n_frames, int)
        return cls(ends, grid, nearest)


class Fisher:
    """The spectra's information about the planes and drifts of one recording, frame by frame.

    Holds the Jacobian (`jacobian`, planes then drifts) at the plan's grid frames and the
    read-out noise there; `window_estimates` sums it over the frames of each window.
    """

    def __init__(self, twin: Twin, session: Session, state: State,
                 basis: tuple[np.ndarray, np.ndarray], plan: WindowPlan):
        self.twin, self.state, self.plan = twin, state, plan
        self.fields, self.to_planes = basis
        jac, expected = [], []
        g = plan.grid
        for lo in range(0, len(g), CHUNK):
            idx = g[lo:lo + CHUNK]
            sub = State(state.kappa[idx], state.drift[idx], state.wl_jitter[idx])
            j, e = jacobian(twin, session, sub, self.fields)
            jac.append(j)
            expected.append(e)
        self.jac = np.concatenate(jac)                    # [G, 15, 125]
        self.expected = np.concatenate(expected)
        self.session_scale = session.noise_scale
        planes = twin.planes_of(state.kappa).reshape(len(state.kappa), -1)
        params = np.linalg.solve(self.to_planes, planes.T).T
        self.x = np.concatenate([params, state.drift], axis=1)   # the true parameters [T, 15]

    def window_estimates(self, window: int, order: int, rng: np.random.Generator,
                         noise_scale: float = 1.0, static: bool = False,
                         chunk: int = 400) -> tuple[np.ndarray, np.ndarray]:
        """The end planes ``[n, 5, 2]`` an efficient estimator reads from ``window`` spectra.

        One estimate per end of the plan, of the newest frame's planes, with its
        plane-curvature s.d. ``[n]`` (1/m, the root mean of the covariance's diagonal).

        ``order``: the motion model within the window, 0 (shape held) or 1 (constant
        velocity); the error is the model's information-weighted fit to the true plane path
        plus a draw of its Cramér–Rao covariance (module docstring). ``noise_scale`` scales the
        read-out noise on top of the session's own. ``static``: ``window`` times the end
        frame's information and no motion (what the window would carry if the shape stood
        still).
        """
        if order not in (0, 1):
            raise ValueError(f'order must be 0 or 1, got {order}')
        ind, common = noise_parts(self.twin, self.expected, noise_scale, self.session_scale)
        inv_d = 1.0 / ind                                  # [G, 125]
        fisher_g = np.einsum('gpb,gb,gqb->gpq', self.jac, inv_d, self.jac)
        ends = self.plan.ends
        p = self.fields.shape[0]
        out, sds = [], []
        for lo in range(0, len(ends), chunk):
            e = ends[lo:lo + chunk]
            cov, bias = self._window(e, window, order, inv_d, common, fisher_g, static)
            c = self.to_planes @ cov @ self.to_planes.T
            est = self.x[e, :p] + bias
            planes = (self.to_planes @ est.T).T + draw_gaussian(c, rng)
            out.append(planes.reshape(len(e), -1, 2))
            sds.append(np.sqrt(np.trace(c, axis1=1, axis2=2) / p))
        return np.concatenate(out), np.concatenate(sds)

    def _window(self, ends, window, order, inv_d, common, fisher_g, static):
        """Cramér–Rao covariance ``[n, 10, 10]`` and bias ``[n, 10]`` of the end planes.

        Of the window model's estimate, to first order, in the parameter coordinates of
        ``self.x``.
        """
        p, q = self.fields.shape[0], self.x.shape[1]
        nearest = self.plan.nearest
        if static:
            if order:
                raise ValueError('a static window has no motion to model')
            g = nearest[ends]
            w = window / (1.0 / inv_d[g] + window * common)
            info = np.einsum('npb,nb,nqb->npq', self.jac[g], w, self.jac[g])
            return np.linalg.inv(info)[:, :p, :p], np.zeros((len(ends), p))
        # sums over the window's frames, tau the lag behind the end (s), r the true
        # parameters' departure from the end's, D the independent noise, J the Jacobian
        s = [0.0, 0.0, 0.0]        # sum tau^k F, k = 0, 1, 2
        fr = [0.0, 0.0]            # sum tau^k F r
        u = [0.0, 0.0]             # sum tau^k J / D
        s_inv = 0.0                # sum 1 / D
        m = 0.0                    # sum (J^T r) / D
        for k in range(window):
            f = ends - k
            g = nearest[f]
            tau = k / RATE_HZ
            r = self.x[f] - self.x[ends]
            jd = self.jac[g] * inv_d[g][:, None, :]
            fg = fisher_g[g]
            for a in range(3):
                s[a] = s[a] + tau ** a * fg
            for a in range(2):
                fr[a] = fr[a] + tau ** a * np.einsum('npq,nq->np', fg, r)
                u[a] = u[a] + tau ** a * jd
            s_inv = s_inv + inv_d[g]
            m = m + np.einsum('npb,np->nb', self.jac[g], r) * inv_d[g]
        if order == 0:
            big_s, h, big_u = s[0], fr[0], u[0]
        else:
            # parameters (end planes a, their rates v, drifts d): frame planes a - tau v
            pl, dr = slice(0, p), slice(p, q)
            big_s = np.concatenate([
                np.concatenate([s[0][:, pl, pl], -s[1][:, pl, pl], s[0][:, pl, dr]], 2),
                np.concatenate([-s[1][:, pl, pl], s[2][:, pl, pl], -s[1][:, pl, dr]], 2),
                np.concatenate([s[0][:, dr, pl], -s[1][:, dr, pl], s[0][:, dr, dr]], 2)], 1)
            h = np.concatenate([fr[0][:, pl], -fr[1][:, pl], fr[0][:, dr]], axis=1)
            big_u = np.concatenate([u[0][:, pl], -u[1][:, pl], u[0][:, dr]], axis=1)
        # the dark reference's error is common to the window's frames (Sherman-Morrison, bin
        # by bin): C^-1 = D^-1 - c D^-1 1 1^T D^-1 / (1 + c 1^T D^-1 1)
        gamma = common / (1.0 + common * s_inv)
        info = big_s - np.einsum('npb,nb,nqb->npq', big_u, gamma, big_u)
        h = h - np.einsum('npb,nb,nb->np', big_u, gamma, m)
        cov = np.linalg.inv(info)
        bias = np.einsum('npq,nq->np', cov, h)
        return cov[:, :p, :p], bias[:, :p]


# -- between-plane bumps -------------------------------------------------------------------------

def between_plane_bumps(twin: Twin) -> tuple[np.ndarray, list[str]]:
    """Unit bumps ``[B, M, 2]`` (peak 1/m) between adjacent planes, per component, and labels.

    A bump is a squared sine over the segments strictly between the two segments each plane
    reads (`Twin.planes_of`), so it is zero where the twin reports the planes: a shape no
    plane oracle can see.
    """
    seg = np.asarray(twin.gratings.plane_segment)
    m = twin.cfg.fiber.n_segments
    fields, labels = [], []
    for i in range(len(seg) - 1):
        a, b = seg[i], seg[i + 1] - 1                      # last segment of plane i, first of i+1
        idx = np.arange(m)
        shape = np.where((idx > a) & (idx < b), np.sin(np.pi * (idx - a) / (b - a)) ** 2, 0.0)
        for comp in range(2):
            f = np.zeros((m, 2))
            f[:, comp] = shape
            fields.append(f)
            labels.append(f'planes {i + 1}-{i + 2}, component {comp + 1}')
    return np.stack(fields), labels


def bump_crb(twin: Twin, session: Session, state: State, basis: tuple[np.ndarray, np.ndarray],
             bumps: np.ndarray, spectra: int = 3) -> np.ndarray:
    """Cramér–Rao s.d. ``[T, B]`` (1/m) of each bump's amplitude from ``spectra`` spectra.

    ``spectra`` times each frame's own information (as ``bench_spectral_limit``), with the
    10 plane curvatures and the drifts estimated beside the bumps.
    """
    fields = np.concatenate([basis[0], bumps])
    out = []
    for lo in range(0, len(state.kappa), CHUNK):
        sub = State(*(getattr(state, f)[lo:lo + CHUNK] for f in ('kappa', 'drift', 'wl_jitter')))
        jac, expected = jacobian(twin, session, sub, fields)
        w = 1.0 / noise_variance(twin, expected)
        info = spectra * np.einsum('tpb,tb,tqb->tpq', jac, w, jac)
        cov = np.linalg.inv(info)
        idx = np.arange(len(basis[0]), len(fields))
        out.append(np.sqrt(cov[:, idx, idx]))
    return np.concatenate(out)


def bump_prior_rms(twin: Twin, fields: np.ndarray, bumps: np.ndarray) -> np.ndarray:
    """RMS ``[B]`` (1/m) over ``fields [N, M, 2]`` of each bump's amplitude beyond the planes.

    The least-squares coefficient of the bump in the field minus the natural spline through
    its planes: how much of that bump the shapes hold where the planes do not see.
    """
    gr = twin.gratings
    resid = fields - spline_curvature(twin.planes_of(fields), gr.plane_s, twin.cfg.fiber)
    coef = np.einsum('nmc,bmc->nb', resid, bumps) / np.einsum('bmc,bmc->b', bumps, bumps)
    return np.sqrt(np.mean(coef ** 2, axis=0))


# -- prior-aware plane oracles -------------------------------------------------------------------

def training_fields(twin: Twin, recordings: int = 10, seconds: float = 8.0, every: int = 20,
                    setups: Sequence[int] = tuple(range(60, 84)),
                    seed: int = TRAIN_SEED) -> tuple[np.ndarray, np.ndarray]:
    """True fields ``[N, M, 2]`` of training recordings, and each one's recording ``[N]``.

    Of the twin's shape prior (``twin.cfg.shape``): ``recordings`` recordings of ``seconds``
    per setup, every ``every``-th frame (consecutive frames are nearly the same shape).
    Seeded by ``seed``, not by any scored column's.
    """
    out, rec = [], []
    n = int(round(seconds * RATE_HZ))
    for s in setups:
        for k in range(recordings):
            stream = SessionStream(twin, twin.setup_id(s), seed, k, RATE_HZ)
            kappa = stream.advance(n).kappa[::every]
            out.append(kappa)
            rec.append(np.full(len(kappa), len(rec)))
    return np.concatenate(out), np.concatenate(rec)


def tip_errors(twin: Twin, fields: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Tip error [mm] of fields ``[N, M, 2]`` against noise-free markers ``[N, 21, 3]`` (m)."""
    pred = markers_from_kappa(fields, twin.cfg.fiber, twin.cfg.mocap)[0]
    return 1e3 * np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1)


PlaneMap = Callable[[np.ndarray], np.ndarray]
"""A plane oracle: plane curvatures ``[N, 5, 2]`` -> curvature field ``[N, M, 2]``."""


def spline_map(twin: Twin) -> PlaneMap:
    """The natural-spline plane oracle (`shapes.spline_curvature`, as `shapes.plane_oracle`)."""
    return lambda planes: spline_curvature(planes, twin.gratings.plane_s, twin.cfg.fiber)


@dataclass
class RegressionMap:
    """Ridge from the 10 plane values to the field, and optionally a model of its residual.

    ``residual`` regresses the ridge's residual on ``features`` of the planes scaled by
    ``scale``.
    """

    ridge: Ridge
    n_segments: int
    scale: float
    residual: object = None
    features: object = None

    def __call__(self, planes: np.ndarray) -> np.ndarray:
        x = planes.reshape(len(planes), -1)
        y = self.ridge.predict(x)
        if self.residual is not None:
            z = x / self.scale
            y = y + self.residual.predict(self.features(z) if self.features else z)
        return y.reshape(len(planes), self.n_segments, 2)


NONLINEAR_CANDIDATES = (
    ('cubic polynomial', 3, (1e-2, 1.0, 1e2)),
    ('quadratic polynomial', 2, (1e-2, 1.0, 1e2)),
    ('RBF kernel ridge', 0.02, (1e-2, 1e-1)),
    ('RBF kernel ridge', 0.05, (1e-2, 1e-1)),
)
"""The nonlinear residual models `fit_plane_maps` chooses among: (name, polynomial degree or
RBF gamma on the planes scaled to unit s.d., ridge penalties)."""


def fit_plane_maps(twin: Twin, fields: np.ndarray, recording: np.ndarray,
                   validation: float = 0.2, kernel_samples: int = 4000,
                   candidates=NONLINEAR_CANDIDATES,
                   alphas: Sequence[float] = tuple(np.logspace(-3, 3, 7))
                   ) -> tuple[dict[str, PlaneMap], dict[str, str]]:
    """The prior-aware plane oracles, fitted on training truth alone.

    ``fields [N, M, 2]`` (`training_fields`) and their recordings ``[N]``.

    The last ``validation`` share of the recordings is held out to choose the ridge penalty
    and the nonlinear model (`NONLINEAR_CANDIDATES`) by the held-out tip median, the figure
    the references are scored by (the field's mean square weights the tip's lever arm
    wrongly); each is fitted on the rest. Kernel ridge fits on at most ``kernel_samples``
    of it, evenly spread (its cost grows with the cube). Returns the maps
    ``{'prior-aware linear', 'prior-aware nonlinear'}`` and the choices made, in words.
    """
    cut = np.quantile(np.unique(recording), 1 - validation)
    tr, va = recording < cut, recording >= cut
    planes = twin.planes_of(fields)
    x, y = planes.reshape(len(planes), -1), fields.reshape(len(fields), -1)
    truth_va = markers_from_kappa(fields[va], twin.cfg.fiber, twin.cfg.mocap)[0]
    m = fields.shape[1]

    def score(f: RegressionMap) -> float:
        return float(np.median(tip_errors(twin, f(planes[va]), truth_va)))

    linear = min((RegressionMap(Ridge(alpha=a).fit(x[tr], y[tr]), m, 1.0) for a in alphas),
                 key=score)
    scale = float(x[tr].std())
    z, resid = x[tr] / scale, y[tr] - linear.ridge.predict(x[tr])
    best, best_score, chosen = linear, score(linear), 'none better than the linear map'
    sub = np.linspace(0, len(z) - 1, min(kernel_samples, len(z))).astype(int)
    for name, param, penalties in candidates:
        for a in penalties:
            if name.endswith('polynomial'):
                feats = PolynomialFeatures(int(param), include_bias=False).fit(z[:1]).transform
                model = Ridge(alpha=a).fit(feats(z), resid)
            else:
                feats = None
                model = KernelRidge(alpha=a, kernel='rbf', gamma=param).fit(z[sub], resid[sub])
            f = RegressionMap(linear.ridge, m, scale, model, feats)
            s = score(f)
            if s < best_score:
                best, best_score, chosen = f, s, f'{name} ({param:g}), penalty {a:g}'
    choices = {'prior-aware linear': f'ridge, penalty {linear.ridge.alpha:g}',
               'prior-aware nonlinear': f'the linear map + {chosen} on its residual'}
    return {'prior-aware linear': linear, 'prior-aware nonlinear': best}, choices
