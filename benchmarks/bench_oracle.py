"""Plane oracles, references for the 5 sensing planes (issue 15 item 1), per split and prior.

**Benchmark only: reads the simulator's ``truth_kappa`` and its constants**, which nothing
downstream of the simulator may use (docs/design.md §5). Rows, each scored against the data
set's ``points`` (what every model is scored against) on the test part of each split:

- ``plane oracle``: the true curvature at the 5 planes -> natural cubic spline along the arc
  -> exact-arc Bishop integration -> the 21 markers (``sim.shapes.plane_oracle``). What a
  model that reads the planes perfectly and knows nothing between them reaches: a reference,
  not a limit (a prior between the planes beats it; ``bench_references.py``).
- ``prior-aware (kriging)``: the same 10 numbers, but the curvature field between the planes
  is a ridge regression fitted on the training part (targets: the curvature fitted to the
  training markers without a dropout, ``sim.shapes.kappa_from_markers``), then integrated:
  the best linear interpolator under the training motion's prior. It stays physical, so it
  transfers.
- ``prior-aware (5-NN)``: 5 nearest neighbours in the 10 plane curvatures -> markers: an
  end-to-end regressor on perfect features, to show what memorising the shape manifold does
  across splits.

``--prior`` instead checks the twin's shape prior against the vendored real recordings,
shapes only (no optics): the plane oracle on the default prior, on ``sim.shapes.REAL_LIKE``
and on the real shapes (the first 60 s of ``1606_3min_first``, as issue 15 measured it, and
both whole recordings). Prints numbers only::

    .venv/bin/python benchmarks/bench_oracle.py --data runs/lr/paper_200x2_s7.npz \
        [--splits random sessions setups] [--seed 0]
    .venv/bin/python benchmarks/bench_oracle.py --prior [--sessions 8 --seconds 40]
"""

import argparse
import dataclasses

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.neighbors import KNeighborsRegressor

from edgefbg_ros.data.dataset.arrays import DatasetError
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.evaluate.metrics import per_sample_errors
from edgefbg_ros.sim.presets import get_preset, preset_of
from edgefbg_ros.sim.shapes import (
    REAL_LIKE,
    ShapeGenerator,
    curvature_at,
    kappa_from_markers,
    load_real_labels,
    markers_from_kappa,
    plane_oracle,
    resample_in_time,
)
from edgefbg_ros.sim.simulate import REAL_ROWS_HZ
from edgefbg_ros.sim.twin import Twin
from edgefbg_ros.sim.twin_config import FiberConfig, MocapConfig, ShapeConfig


def _row(name, pred, truth):
    tip, rmse = per_sample_errors(pred, truth)
    return f'{name:<26} {np.nanmedian(tip):8.2f} {np.nanmedian(rmse):8.2f} {len(tip):7d}'


def _sim_config(ds):
    """Fiber and mocap of the data set's simulator run (from its meta)."""
    cfg = get_preset(preset_of(ds.meta))
    saved = ds.meta.get('config', {})
    fiber = dict(saved.get('fiber', {}))
    if 'plane_s' in fiber:
        fiber['plane_s'] = tuple(fiber['plane_s'])
    return dataclasses.replace(cfg, fiber=dataclasses.replace(cfg.fiber, **fiber),
                               mocap=dataclasses.replace(cfg.mocap, **saved.get('mocap', {})))


def _plane_s(cfg, sensors):
    return {int(s): np.asarray(Twin(cfg, int(s)).gratings.plane_s) for s in np.unique(sensors)}


def oracle_points(ds) -> np.ndarray:
    """The plane-curvature oracle's markers ``[N, 21, 3]`` (m) for a data set loaded with
    ``with_truth=True`` (each sensor's own plane positions)."""
    cfg = _sim_config(ds)
    oracle = np.empty_like(ds.points, dtype=float)
    for sensor, ps in _plane_s(cfg, ds.sensor).items():
        m = ds.sensor == sensor
        oracle[m] = plane_oracle(ds.truth['kappa'][m].astype(float), ps, cfg.fiber, cfg.mocap)
    return oracle


def splits(args):
    ds = load_dataset(args.data, with_truth=True)
    if 'kappa' not in ds.truth:
        raise SystemExit(f'{args.data}: no truth_kappa (simulate it with edgefbg simulate)')
    cfg = _sim_config(ds)
    fib, mc = cfg.fiber, cfg.mocap
    planes = _plane_s(cfg, ds.sensor)
    oracle = oracle_points(ds)
    feats = ds.truth['kappa'].reshape(len(ds), -1).astype(float)
    print(f'{args.data}: {len(ds)} samples, planes {np.round(planes[min(planes)], 3).tolist()} m')
    for kind in args.splits:
        try:
            part = split_indices(ds, kind, seed=args.seed)
        except DatasetError as exc:
            print(f'\n{kind} split: {exc}')
            continue
        tr, te = part.train, part.test
        tr = tr[np.isfinite(ds.points[tr]).all(axis=(1, 2))]
        if len(te) == 0:
            print(f'\n{kind}: empty test part')
            continue
        truth = ds.points[te]
        field = kappa_from_markers(ds.points[tr], fib)
        # the fitted curve's base normals are its own: map them onto truth_kappa's by least
        # squares at the planes of the training part (a 2 x 2 rotation for a clamped base)
        at = curvature_at(field, fib, planes[min(planes)]).reshape(-1, 2)
        align = np.linalg.lstsq(at, ds.truth['kappa'][tr].reshape(-1, 2), rcond=None)[0]
        field = (field @ align).reshape(len(tr), -1)
        krig = Ridge(alpha=1e-3).fit(feats[tr], field)
        field_te = krig.predict(feats[te]).reshape(len(te), fib.n_segments, 2)
        knn = KNeighborsRegressor(5).fit(feats[tr], ds.points[tr].reshape(len(tr), -1))
        print(f'\n{kind} split (seed {args.seed}): train {len(tr)}, test {len(te)}')
        print(f'{"method":<26} {"tip med":>8} {"RMSE med":>8} {"n":>7}   [mm]')
        print(_row('plane oracle', oracle[te], truth))
        print(_row('prior-aware (kriging)', markers_from_kappa(field_te, fib, mc)[0], truth))
        print(_row('prior-aware (5-NN)', knn.predict(feats[te]).reshape(-1, 21, 3), truth))


def _oracle_tip(kappa, fib, mc):
    pred = plane_oracle(curvature_at(kappa, fib, fib.plane_s), fib.plane_s, fib, mc)
    truth = markers_from_kappa(kappa, fib, mc)[0]
    return 1e3 * np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1)


def prior(args):
    fib, mc = FiberConfig(), MocapConfig()
    frames = int(args.seconds * 100)
    print(f'plane-oracle tip error against the noise-free markers, shapes only [mm]; twin: '
          f'{args.sessions} sessions x {args.seconds:g} s at 100 Hz')
    print(f'{"motion":<40} {"median":>7} {"p25":>7} {"p75":>7}  per-session medians')
    for name, shape in (('twin, default prior', ShapeConfig()), ('twin, REAL_LIKE', REAL_LIKE)):
        tips = [_oracle_tip(ShapeGenerator(shape, fib, 100.0, np.random.default_rng(
            [args.seed, k])).next(frames), fib, mc) for k in range(args.sessions)]
        t = np.concatenate(tips)
        per = ' '.join(f'{np.median(x):.0f}' for x in tips)
        print(f'{name:<40} {np.median(t):7.2f} {np.percentile(t, 25):7.2f} '
              f'{np.percentile(t, 75):7.2f}  {per}')
    rows = int(60 * REAL_ROWS_HZ) + 2
    real = {n: load_real_labels(n)[0] for n in ('1606_3min_first', '1606_3min_second')}
    cases = [('real 1606_3min_first, first 60 s', [real['1606_3min_first'][:rows]]),
             ('real, both whole recordings', list(real.values()))]
    for name, labels in cases:
        t = np.concatenate([_oracle_tip(resample_in_time(kappa_from_markers(lab, fib),
                                                         REAL_ROWS_HZ, 100.0), fib, mc)
                            for lab in labels])
        print(f'{name:<40} {np.median(t):7.2f} {np.percentile(t, 25):7.2f} '
              f'{np.percentile(t, 75):7.2f}')


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--data', nargs='+')
    ap.add_argument('--splits', nargs='+', default=['random', 'sessions', 'setups'])
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--prior', action='store_true', help='shape-prior realism instead')
    ap.add_argument('--sessions', type=int, default=8)
    ap.add_argument('--seconds', type=float, default=40.0)
    args = ap.parse_args()
    if args.prior:
        prior(args)
    elif args.data:
        splits(args)
    else:
        ap.error('give --data or --prior')


if __name__ == '__main__':
    main()
