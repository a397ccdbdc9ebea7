"""CRB-noised planes through the spline oracle: a reference for reading the planes from spectra.

``bench_oracle`` gives the error of the spline plane oracle fed the 5 true plane curvatures;
this feeds it the planes an efficient unbiased estimator reads from three noisy spectra, so a
target can be judged against what the sensor's light carries about the planes (issue 15 item
1: "how much more the spectra carry"). It is a reference, not a bound on the tip error: the
Cramér–Rao covariance bounds unbiased estimators of the planes, but the spline between them is
one estimator's interpolation, and a prior over shapes beats it from the same noisy planes
(``bench_references.py``, issue 35). **Benchmark only: it uses the twin's forward model, its
constants and the true state behind every frame**, which nothing downstream of the simulator
may (docs/design.md §5).

Method: the Cramér–Rao bound of the plane curvatures' covariance, per frame.

- Parameters: the 10 plane curvatures (2 Bishop components at 5 planes) as a natural-spline
  perturbation of the true curvature field through the planes (so the bend loss and the
  polarization of the whole fiber follow it), and the 5 drifts of `sessions.Drifts`
  (temperature, twist, source power, SLED centre, wavelength calibration).
- Jacobian ``[125, 15]`` of the noise-free counts (`Twin.expected_spectra`) by central
  differences at the true state (`SessionStream.advance`).
- Noise per bin from the readout model (`Spectrometer.read_out`): shot and read noise, ADC
  rounding, the dark reference's error; a saturated bin carries nothing. Checked here against
  ``read_out`` itself (``noise model check``).
- Fisher information of a sample's three spectra: 3 x the newest frame's (10 ms apart the
  shape and drifts hardly move). Tiers, each estimating more alongside the planes (the Schur
  complement): drifts **known**; drifts **estimated**; and the **session's polarization**
  (the lead's small per-recording turn, 3 angles, with its prior spread
  ``nuisance.session_polarization_deg`` as prior information: what a memoryless model
  trained on the setup can know of it); and the **setup constants** with no prior (the lead's
  polarization, analyser angle, twist rate, back-reflection level: a never-seen setup before
  any calibration).
- The Cramér–Rao covariance is drawn as an error on the true plane curvatures; the spline plane
  oracle (`shapes.plane_oracle`) integrates them to markers; the tip error against the
  noise-free markers is what an efficient unbiased estimator of the planes would make if it
  knew nothing between them.

The covariance bounds unbiased plane estimators that know what each column says they know;
the tip error does not bound anything: a prior over shapes (what training teaches) does better
between the planes, and where the spectra are ambiguous. The shared Fisher code is
`edgefbg_ros.evaluate.references`. The columns are those of ``bench_generalize`` (same seeds
and setups, every ``--stride``-th frame)::

    .venv/bin/python benchmarks/bench_spectral_limit.py [--stride 10] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from edgefbg_ros.evaluate.references import (
    CHUNK,
    DRIFT_STEPS,
    RATE_HZ,
    draw_gaussian,
    fisher,
    noise_variance,
    plane_basis,
)
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.shapes import markers_from_kappa, plane_oracle
from edgefbg_ros.sim.simulate import real_shape_sources
from edgefbg_ros.sim.twin import SessionStream, State, Twin

SPECTRA_PER_SAMPLE = 3


def _tip_mm(twin: Twin, planes: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Tip error [mm] of the plane oracle fed ``planes`` against the markers ``truth``."""
    cfg = twin.cfg
    pred = plane_oracle(planes, twin.gratings.plane_s, cfg.fiber, cfg.mocap)
    return 1e3 * np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1)


def bound_errors(twin: Twin, session, state, basis, rng, stride: int) -> dict[str, np.ndarray]:
    """Tip errors [mm] of the plane oracle fed the true planes and the Cramér–Rao draws, every
    ``stride``-th frame; ``basis``: `plane_basis` of ``twin``."""
    cfg = twin.cfg
    fields, to_planes = basis
    keep = np.arange(SPECTRA_PER_SAMPLE - 1, len(state.kappa), stride)
    out: dict[str, list] = {'plane oracle': []}
    sd: dict[str, list] = {}
    for lo in range(0, len(keep), CHUNK):
        idx = keep[lo:lo + CHUNK]
        sub = State(state.kappa[idx], state.drift[idx], state.wl_jitter[idx])
        info = SPECTRA_PER_SAMPLE * fisher(twin, session, sub, fields)
        p = len(fields)
        q = p + len(DRIFT_STEPS)
        pol = q + 3
        with_prior = info[:, :pol, :pol].copy()
        sd_axis = np.deg2rad(cfg.nuisance.session_polarization_deg) / np.sqrt(3)
        with_prior[:, q:pol, q:pol] += np.eye(3) / sd_axis**2
        cov = {'known': np.linalg.inv(info[:, :p, :p]),
               'estimated': np.linalg.inv(info[:, :q, :q])[:, :p, :p],
               'and session polarization estimated': np.linalg.inv(with_prior)[:, :p, :p],
               'and setup constants estimated': np.linalg.inv(info)[:, :p, :p]}
        truth_planes = twin.planes_of(sub.kappa)
        truth = markers_from_kappa(sub.kappa, cfg.fiber, cfg.mocap)[0]
        out['plane oracle'].append(_tip_mm(twin, truth_planes, truth))
        for name, c in cov.items():
            c = to_planes @ c @ to_planes.T
            draw = draw_gaussian(c, rng)
            out.setdefault(f'spectra, drifts {name}', []).append(
                _tip_mm(twin, truth_planes + draw.reshape(-1, 5, 2), truth))
            sd.setdefault(name, []).append(np.sqrt(np.trace(c, axis1=1, axis2=2) / p))
    res = {k: np.concatenate(v) for k, v in out.items()}
    res.update({f'plane sd, drifts {k} [1/m]': np.concatenate(v) for k, v in sd.items()})
    return res


def columns() -> dict[str, list[tuple[int, int, int, float, object]]]:
    """``bench_generalize``'s columns as (setup, seed, session, seconds, real shapes) runs."""
    return {
        'sessions (setups 0-23, seed 7)': [(s, 7, k, 0.55, None) for s in range(24)
                                           for k in range(2)],
        'new setups 24-26 (seed 4242)': [(s, 4242, k, 5.0, None) for s in range(24, 27)
                                         for k in range(4)],
        '60 s, setup 0 (seed 7)': [(0, 7, 0, 60.0, None)],
        'real shapes, setup 0': [(0, 7, 0, 60.0, '1606_3min_first')],
    }


def noise_check(twin: Twin, rng) -> float:
    """Median ratio of ``read_out``'s empirical variance to `noise_variance` (1 = the model)."""
    stream = SessionStream(twin, 0, 7, 0, RATE_HZ)
    state = stream.advance(1)
    expected = twin.expected_spectra(state.kappa, stream.session, state.drift, state.wl_jitter)
    sp = twin.spectrometer               # a new dark reference per draw: its error is noise
    draws = np.stack([sp.read_out(expected, rng, sp.dark_reference(rng))[0]
                      for _ in range(4000)])
    return float(np.median(draws.var(axis=0) / noise_variance(twin, expected)[0]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--stride', type=int, default=10, help='every n-th frame (default 10)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the bound draws')
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = get_preset(args.preset)
    twin = Twin(cfg)
    rng = np.random.default_rng(args.seed)
    print(f'noise model check (read_out variance / modelled, median over bins): '
          f'{noise_check(twin, rng):.3f}')
    stride = max(1, args.stride)
    rows = []
    basis = plane_basis(twin)
    for name, runs in columns().items():
        parts = []
        for setup, seed, k, seconds, real in runs:
            n = int(round(seconds * RATE_HZ)) + SPECTRA_PER_SAMPLE - 1
            src = None if real is None else real_shape_sources(real, cfg, n, RATE_HZ)[0]
            stream = SessionStream(twin, twin.setup_id(setup), seed, k, RATE_HZ,
                                   kappa_source=src)
            state = stream.advance(n if src is None else min(n, len(src)))
            step = stride if seconds > 1 else max(1, stride // 5)
            parts.append(bound_errors(twin, stream.session, state, basis, rng, step))
        r = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        rows.append((name, len(r['plane oracle']), {key: np.median(v) for key, v in r.items()}))
    keys = [k for k in rows[0][2] if not k.startswith('plane sd')]
    print('\ntip median [mm] of the spline plane oracle against the noise-free markers '
          '(references, not bounds; the Cramér–Rao plane-curvature s.d., 1/m, in brackets)\n')
    print('| column | n | ' + ' | '.join(keys) + ' |')
    print('|---|---:|' + '---:|' * len(keys))
    for name, n, med in rows:
        cells = [f'{med[k]:.1f}' + (f' ({med[sdk]:.2f})' if (sdk := 'plane sd, drifts '
                 + k.removeprefix('spectra, drifts ') + ' [1/m]') in med else '') for k in keys]
        print(f'| {name} | {n} | ' + ' | '.join(cells) + ' |')
    print(f'\n{time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
