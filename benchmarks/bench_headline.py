"""Headline table (issue 35 item 4): what to expect on a real fiber, in one run.

Rows: the shipped model (``contract.SHIPPED_MODEL``; ``--models NAME=FILE ...`` for other or
more model files, each a row, with Tukey's HSD between them per column); the classical
mode-field method fitted as a user would, on recordings with mocap of the known setups
(``bench_transfer``'s known set: setups 0-23, 2 x 2 s, seed 31; the new setups after
calibration: on the same seconds ``edgefbg calibrate`` gets); and two references of
``bench_references`` (the spline plane oracle from the true planes; the prior-aware linear map
from the planes an efficient estimator reads from 3 spectra, Cramér–Rao noise), which read the
twin's truth and are no bounds. Columns, for each shape prior (the realistic
``shapes.REAL_LIKE``, the twin's default, preset ``paper``: the headline; the smooth
``shapes.SMOOTH``, preset ``smooth``, the default until 2026-12-24: continuity with the figures
so far; the shipped model trained on the smooth one, and the classical method and the
references' maps are fitted on recordings of the column's prior):

- never-seen recordings of the known setups 0-23 (2 x 0.55 s each, seed 7);
- never-seen setups 24-35 (4 x 5 s, seed 4242), uncalibrated;
- never-seen setups after 30 s of ``edgefbg calibrate`` (``bench_transfer.transfer_errors``:
  calibration recording seed 41, test recording seed 42 of ``--test-seconds``; the first
  ``--calibrated-setups`` of 24-35, calibration being the expensive column);
- a 60-s recording of setup 0 (seed 7);
- setup 0 driven by the shapes of both whole vendored real recordings (``sim/real_shapes``);
- the first column's recordings at twice the read-out noise (``bench_noise``'s k = 2).

A model of the recent past (docs/design.md §4, a state) runs each recording frame by frame
in stamp order from zero states, as ``infer`` runs a stream (``evaluate.predictors.predict``);
the calibrated column as ``bench_transfer`` runs it. Tip median [mm] (in brackets the
interquartile range) against the twin's noise-free markers,
except the calibrated column, which ``bench_transfer`` scores against the recorded markers
(what a user has). The model and classical rows see only spectra (and, to be fitted, the
recorded markers); the references' recordings are ``bench_references``' draws of the same
setups and seeds (every 10th frame after a 30-frame window; the 0.55-s recordings every 2nd).
Prints a stamped markdown table.

    .venv/bin/python benchmarks/bench_headline.py [--quick] [--calibrated-setups 1]
        [--models "shipped model=models/edgefbg_siamese.onnx" temporal=FILE.onnx]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_noise  # noqa: E402
import bench_references as br  # noqa: E402
import bench_transfer  # noqa: E402
from bench_tables import as_dataset, named_models, print_tukey  # noqa: E402

from edgefbg_ros.baselines import fit_baseline  # noqa: E402
from edgefbg_ros.cli.simulate import sim_override  # noqa: E402
from edgefbg_ros.contract import SHIPPED_MODEL  # noqa: E402
from edgefbg_ros.evaluate import references as ref  # noqa: E402
from edgefbg_ros.evaluate.predictors import predict  # noqa: E402
from edgefbg_ros.runtime.onnx_model import ShapeModel  # noqa: E402
from edgefbg_ros.sim import simulate_dataset  # noqa: E402
from edgefbg_ros.sim.presets import get_preset  # noqa: E402
from edgefbg_ros.sim.shapes import load_real_labels  # noqa: E402
from edgefbg_ros.sim.twin import Twin  # noqa: E402

PRIORS = {'realistic prior (`paper`, the default)': 'paper', 'smooth prior (`smooth`)': 'smooth'}
COLUMNS = ('sessions', 'new setups', 'new setups, 30 s calibrate', '60 s', 'real shapes',
           'sessions, 2x read-out noise')
CALIBRATE, NOISY = COLUMNS[2], COLUMNS[5]
MODEL, CLASSICAL = 'shipped model', 'classical mode-field'
REFS = (('spline plane oracle, true planes', br.ORACLES[0], br.TRUE),
        ('prior-aware linear, planes from 3 spectra (CRB noise)', br.ORACLES[1],
         br.SETTINGS[0][0]))
REF_ROWS = (CLASSICAL,) + tuple(r[0] for r in REFS)


def scored_sets(preset: str, quick: bool, cache: dict,
                overrides: dict) -> dict[str, tuple[np.ndarray, ...]]:
    """(spectra samples, noise-free markers, recording ids, stamps ns) of each column but the
    calibrated one; the real-shape recordings once (the shapes, not the prior, drive them);
    ``overrides``: twin settings (``--set``) of every recording."""
    def sim(**kw):
        d = simulate_dataset(preset, **kw, **overrides)
        keys = as_dataset(d, 'bench_headline').recording_keys()
        return d['spectra'], d['truth_points'], keys, d['stamp_ns']
    real = [lab for name in br.REAL[:1 if quick else 2] for lab in load_real_labels(name)]
    sets = {
        'sessions': sim(sessions=1 if quick else 2, seconds=0.55, seed=7, setups=4 if quick
                        else 24),
        'new setups': sim(sessions=1 if quick else 4, seconds=2.0 if quick else 5.0,
                          seed=4242, setups=2 if quick else 12, first_setup=24),
        '60 s': sim(sessions=1, seconds=10.0 if quick else 60.0, seed=7),
    }
    if 'real' not in cache:
        cache['real'] = sim(sessions=1, seconds=20.0 if quick else 1e4, seed=7, real_shapes=real)
    sets['real shapes'] = cache['real']
    noisy, period_ns = [], int(round(1e9 / bench_noise.RATE_HZ))
    for k, (e, r, t) in enumerate(bench_noise.recordings(preset, 4 if quick else 24,
                                                         1 if quick else 2, 0.55, 7,
                                                         **overrides)):
        x = bench_noise.samples(e + 2.0 * (r - e))
        noisy.append((x, t, np.full(len(x), k), period_ns * np.arange(len(x), dtype=np.int64)))
    sets[NOISY] = tuple(np.concatenate(parts) for parts in zip(*noisy))
    return sets


def tip(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-sample tip error (mm)."""
    return 1e3 * np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1)


def user_rows(preset: str, models: dict[str, ShapeModel], args,
              cache: dict) -> dict[str, dict[str, np.ndarray]]:
    """``{column: {row: tip errors}}`` of the model files and the classical method."""
    known = simulate_dataset(preset, sessions=2, seconds=2.0, seed=31,
                             setups=4 if args.quick else 24, **args.overrides)
    classical = fit_baseline('modefield', as_dataset(known, 'bench_headline'))
    out = {}
    for col, (x, truth, rec, stamps) in scored_sets(preset, args.quick, cache,
                                                     args.overrides).items():
        out[col] = {name: tip(predict(m, x, recordings=rec, stamps=stamps), truth)
                    for name, m in models.items()}
        out[col][CLASSICAL] = tip(classical.predict(x), truth)
    if not args.calibrated_setups:
        return out
    targs = bench_transfer.parser().parse_args(
        ['--models', *(f'{name}={m.path}' for name, m in models.items()), '--lengths', '30',
         '--new-setups', *map(str, range(24, 24 + args.calibrated_setups)),
         '--test-seconds', str(args.test_seconds), '--known-setups', '1',
         '--known-sessions', '1', '--steps', str(args.steps), '--threads', '2',
         '--preset', preset])
    errs, rows = bench_transfer.transfer_errors(targs)
    out[CALIBRATE] = {name: np.concatenate(errs[rows[name][0]][30.0]) for name in models}
    out[CALIBRATE][CLASSICAL] = np.concatenate(errs['classical (b)'][30.0])
    return out


def reference_rows(preset: str, args, cache: dict) -> dict[str, dict[str, np.ndarray]]:
    """``{column: {reference: tip errors}}`` from ``bench_references``' machinery; the real-shape
    column's planes are measured once (the shapes, not the prior, drive it)."""
    twin = Twin(get_preset(preset, **args.overrides))
    rng = np.random.default_rng(args.seed)
    train = dict(recordings=3, seconds=4.0, setups=range(60, 72)) if args.quick else {}
    fields, rec = ref.training_fields(twin, **train)
    maps, _ = ref.fit_plane_maps(twin, fields, rec, candidates=())
    maps[br.ORACLES[0]] = ref.spline_map(twin)
    bumps, _ = ref.between_plane_bumps(twin)
    grid = 10 if args.quick else 5  # bench_references' --grid 5 (doubled with --quick)
    cols = {}
    for name, runs in br.columns(args.quick, 10).items():
        if name == 'real shapes' and 'real' in cache:
            cols[name] = cache['real']
            continue
        got, _ = br.measure(twin, runs, rng, grid, name == 'sessions', 1, bumps)
        cols[name] = got['']
        if br.NOISY in got:
            cols[NOISY] = got[br.NOISY]
    cache['real'] = cols['real shapes']
    cols = dict(zip(['sessions', 'new setups', '60 s', 'real shapes', NOISY],
                    [cols[c] for c in ('sessions', 'new setups', '60 s', 'real shapes', NOISY)]))
    out = {c: {row: ref.tip_errors(twin, maps[oracle](col.planes[key]), col.truth)
               for row, oracle, key in REFS} for c, col in cols.items()}
    out[CALIBRATE] = out['new setups']  # the references know the setup's constants
    return out


def cell(e: np.ndarray | None) -> str:
    """``median (IQR)`` in mm, or a dash."""
    if e is None or not len(e):
        return '–'
    q1, q2, q3 = np.nanpercentile(e, [25, 50, 75])
    return f'{q2:.1f} ({q3 - q1:.1f})'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='small columns (development)')
    ap.add_argument('--calibrated-setups', type=int, default=None,
                    help='new setups calibrated, from 24 (default 1; 0: no calibrated '
                         'column)')
    ap.add_argument('--test-seconds', type=float, default=None,
                    help='seconds of each calibrated setup\'s test recording (default 10)')
    ap.add_argument('--steps', type=int, default=None,
                    help='calibration steps (default bench_transfer\'s 200; 40 with --quick)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the references\' noise draws')
    ap.add_argument('--models', nargs='+', default=[f'{MODEL}={br.REPO / SHIPPED_MODEL}'],
                    metavar='NAME=MODEL.onnx', help='the model rows (default: the shipped file)')
    ap.add_argument('--set', dest='overrides', action='append', type=sim_override, default=[],
                    metavar='SECTION.FIELD=VALUE',
                    help='a twin setting of every recording and reference, repeatable (e.g. '
                         'optics.bend_optics_scale=3, docs/physics.md §5); not with the '
                         'calibrated column')
    ap.add_argument('--priors', nargs='+', choices=sorted(PRIORS.values()),
                    default=list(PRIORS.values()), help='the shape priors (default both)')
    args = ap.parse_args()
    args.overrides = dict(args.overrides)
    if args.overrides and args.calibrated_setups:
        ap.error('--set needs --calibrated-setups 0 (bench_transfer simulates the twin\'s '
                 'presets as they are)')
    args.calibrated_setups = 1 if args.calibrated_setups is None else args.calibrated_setups
    args.test_seconds = args.test_seconds or (3.0 if args.quick else 10.0)
    args.steps = args.steps or (40 if args.quick else 200)
    t0 = time.perf_counter()
    start = br.stamp()
    models = {name: ShapeModel(path, intra_op_threads=2)
              for name, path in named_models(args.models).items()}
    table, cache, user_cache = {}, {}, {}
    priors = {title: preset for title, preset in PRIORS.items() if preset in args.priors}
    for title, preset in priors.items():
        errs = user_rows(preset, models, args, user_cache)
        for col, refs in reference_rows(preset, args, cache).items():
            if col in errs:
                errs[col] |= refs
        table[title] = errs
        print(f'{title}: done, {time.perf_counter() - t0:.0f} s', file=sys.stderr, flush=True)
    first = next(iter(models))
    n = {c: len(table[next(iter(priors))].get(c, {}).get(first, ())) for c in COLUMNS}
    twin = ', '.join(f'`{k}={v}`' for k, v in args.overrides.items()) or 'as preset'
    print(f'\n*{start}; wall {time.perf_counter() - t0:.0f} s, load average at the end '
          f'{os.getloadavg()[0]:.1f}; twin settings: {twin}*\n')
    files = '; '.join(f'{name}: `{m.path}` (sha256 {m.sha256[:12]})' for name, m in models.items())
    calibrated = (f'setups {", ".join(map(str, range(24, 24 + args.calibrated_setups)))}, '
                  f'{args.test_seconds:g} s test recording each, {args.steps} steps'
                  if args.calibrated_setups else 'not run (--calibrated-setups 0)')
    print(f'Models: {files}; calibrated column: {calibrated}. Tip median [mm] (IQR); n = the '
          'model rows\' samples (the references\' are fewer):\n')
    print('| row | ' + ' | '.join(f'{c} (n={n[c]})' for c in COLUMNS) + ' |')
    print('|---|' + '---:|' * len(COLUMNS))
    for title, errs in table.items():
        print(f'| **{title}** |' + ' |' * len(COLUMNS))
        for r in (*models, *REF_ROWS):
            print(f'| {r} | ' + ' | '.join(cell(errs.get(c, {}).get(r)) for c in COLUMNS)
                  + ' |')
    if len(models) > 1:
        print('\nTukey HSD between the model rows, per column (consecutive samples are '
              'correlated: the p-values are optimistic):\n')
        for title, errs in table.items():
            for c in COLUMNS:
                if all(name in errs.get(c, {}) for name in models):
                    print_tukey({name: errs[c][name] for name in models}, label=f'{title}, {c}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
