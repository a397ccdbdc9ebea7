"""Issue 34's scenario on the twin, in one run: a user's own fiber on its third lab day.

A fiber the shipped model never saw (twin sensor ``--sensor``: its own gratings, comb and
plane positions) is recorded as a user would: ``--recordings`` recordings of ``--seconds`` on
each of two lab days (setups 0 and 1 of that sensor), one 20-s validation recording of day 1,
then a third day (setup 2) whose source is ``--brighter`` brighter. The user's path of the
README ("Your own fiber"): ``edgefbg train --init-from MODEL --init-scaling refit`` on the two
days for ``--minutes`` (with ``--val``), ``edgefbg export --training-data`` (shape limits and
input score of the user's recordings), then ``edgefbg calibrate`` on the first
``--calibrate-seconds`` of the third day's first recording (its default, ``auto``: the
corrections and the fine-tune of every layer where it beats them on the tail by a quarter;
with ``--corrections-alone`` also the corrections alone), scored on its second recording.

``--arms`` repeats the fine-tuning, export and calibration for each input scaling (issue 34
item 3), ``NORMALIZATION[:C]``: ``train --input-normalization`` (``none``, the paper's raw
counts; ``frame``, each spectrum over its own mean count, docs/physics.md §5 "What a new day
changes") and ``--input-noise-floor C`` (the regularized whitening); each arm gets the same
budget, and Tukey's HSD compares them on each test.

Rows, tip median [mm] (mean) against the recorded markers: new recordings of the two known
days; the third day uncalibrated, and after calibrate; the references beside them: the
training data's mean shape and a straight fiber (what a model that ignores its input gives),
the classical mode-field method fitted on the two days, and the plane-curvature oracle (the
true curvature at the 5 planes, integrated: **reads the twin's truth**, a reference, no bound)
of the known days' new recordings. Then issue 34's targets, each with its measured value:

- the third day uncalibrated never worse than the training data's mean shape, and at least 95 %
  of its frames whose tip error is above 50 mm flagged by the plausibility gate or the input
  score (`runtime.plausibility`, `runtime.input_score`, as ``infer`` judges them, frame by
  frame);
- the third day after calibrate within 1.5x the known days' new recordings;
- the known days' new recordings: the input score quiet (at or below its threshold) for at
  least 99 % of their frames (issue 34 item 2), and within 1.5x the plane oracle;
- an arm ``twin:NORMALIZATION`` is the README's path with the twin of the user's fiber (issue
  34 item 4): ``edgefbg twin fit`` on the two days' recordings, then the same fine-tune on
  ``--data sim:FIBER.yaml`` (new simulated days of the fitted fiber every epoch, setup indices
  from 100 on, so no simulated day is one of the scenario's three) with the two days beside
  them; its target: the third day uncalibrated within 2x the known days.

    .venv/bin/python benchmarks/bench_your_fiber.py [--minutes 5] [--seconds 30]
        [--recordings 4] [--sensor 3] [--preset paper] [--threads 2]
        [--arms none,frame,frame:3,twin:frame] [--corrections-alone]

The issue's own scenario used 8 recordings of 150 s, 30 min of fine-tuning and the smooth
prior; the defaults here are smaller, so that one run takes minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_oracle import oracle_points
from bench_tables import as_dataset, print_tukey, tip_errors

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.data.dataset.load import dataset_from_arrays, save_dataset
from edgefbg_ros.learn.calibrate.fit import CalibrationConfig, calibrate_file
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.plausibility import ShapeLimits
from edgefbg_ros.sim import get_preset, simulate_dataset
from edgefbg_ros.sim.fitted_fiber import load_fitted_fiber

REPO = Path(__file__).resolve().parents[1]
FLAG_ABOVE_MM = 50.0
"""Issue 34: frames whose tip error is above this must be flagged by the checks."""


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--model', default=str(REPO / SHIPPED_MODEL))
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--sensor', type=int, default=3, help='the user\'s fiber (a twin sensor)')
    ap.add_argument('--recordings', type=int, default=4, help='recordings per known day')
    ap.add_argument('--seconds', type=float, default=30.0, help='seconds per recording')
    ap.add_argument('--minutes', type=float, default=5.0, help='fine-tuning budget')
    ap.add_argument('--calibrate-seconds', type=float, default=30.0)
    ap.add_argument('--brighter', type=float, default=0.10,
                    help="the third day's source, relative (default +10 %%)")
    ap.add_argument('--arms', default='none',
                    help='input scalings to fine-tune, comma-separated NORMALIZATION[:C] '
                    '(train --input-normalization, --input-noise-floor C), e.g. '
                    'none,frame,frame:3; twin:NORMALIZATION fine-tunes on the fitted twin '
                    'of the fiber beside the two days')
    ap.add_argument('--twin-setups', type=int, default=8,
                    help='twin arms: new simulated days per epoch (default 8)')
    ap.add_argument('--twin-seconds', type=float, default=12.0,
                    help='twin arms: simulated seconds per day and epoch, in 4 recordings '
                    '(default 12)')
    ap.add_argument('--corrections-alone', action='store_true',
                    help="also calibrate with the corrections alone (auto's fine-tune left out)")
    ap.add_argument('--seed', type=int, default=300)
    ap.add_argument('--threads', type=int, default=2)
    return ap


def _sim(args, seed: int, sessions: int, seconds: float, first_setup: int, setups: int,
         **overrides) -> dict:
    return simulate_dataset(args.preset, sessions=sessions, seconds=seconds, seed=seed,
                            setups=setups, first_setup=first_setup, first_sensor=args.sensor,
                            **overrides)


def _median(e: np.ndarray) -> str:
    return f'{np.nanmedian(e):.1f} ({np.nanmean(e):.1f})'


def main() -> int:
    args = parser().parse_args()
    t0 = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix='bench_your_fiber_'))
    train = _sim(args, args.seed, args.recordings, args.seconds, 0, 2)
    val = _sim(args, args.seed + 1, 1, 20.0, 0, 1)
    known = _sim(args, args.seed + 2, 1, args.seconds, 0, 2)
    peak = get_preset(args.preset).spectrometer.peak_counts
    day3 = _sim(args, args.seed + 3, 2, max(args.seconds, args.calibrate_seconds / 0.8 + 1), 2,
                1, spectrometer__peak_counts=peak * (1 + args.brighter))
    paths = {name: save_dataset(work / f'{name}.npz', {k: v for k, v in d.items()
                                                       if not k.startswith('truth_')})
             for name, d in (('train', train), ('val', val), ('known', known))}
    print(f'simulated in {time.perf_counter() - t0:.0f} s (sensor {args.sensor}, '
          f'{args.preset}); fine-tuning {args.model} for {args.minutes:g} min', flush=True)
    train_ds = as_dataset(train, 'bench_your_fiber')
    classical = fit_baseline('modefield', train_ds)
    mean_shape = np.nanmean(train['points'], axis=0)
    straight = np.zeros_like(mean_shape)
    straight[:, 0] = np.linspace(0.0, get_preset(args.preset).fiber.length, len(straight))
    oracle = oracle_points(dataset_from_arrays(known, with_truth=True, source='bench'))
    first = day3['session'] == day3['session'].min()
    cal = as_dataset({k: v[first] if isinstance(v, np.ndarray) and len(v) == len(first)
                      else v for k, v in day3.items()}, 'bench_your_fiber')
    x3, y3 = day3['spectra'][~first], day3['points'][~first]
    references = {
        'new recordings of the known days': {
            'classical mode-field (fitted on the 2 days)': tip_errors(
                classical.predict(known['spectra']), known['points']),
            'plane oracle (reference)': tip_errors(oracle, known['points']),
            'training mean shape': tip_errors(np.broadcast_to(mean_shape, known['points'].shape),
                                              known['points'])},
        'the third day, uncalibrated': {
            'classical mode-field (fitted on the 2 days)': tip_errors(classical.predict(x3), y3),
            'training mean shape': tip_errors(np.broadcast_to(mean_shape, y3.shape), y3),
            'straight fiber': tip_errors(np.broadcast_to(straight, y3.shape), y3)}}
    arms = [_arm(args, spec, work, paths, known, cal, x3, y3) for spec in args.arms.split(',')]

    print(f'\n*{time.strftime("%Y-%m-%d")}, {args.preset} twin, sensor {args.sensor}, '
          f'{args.recordings} x {args.seconds:g} s on each of 2 days, each input scaling '
          f'fine-tuned {args.minutes:g} min from {Path(args.model).name}; wall '
          f'{time.perf_counter() - t0:.0f} s*\n')
    print('| test | estimator | tip median (mean) [mm] |\n|---|---|---:|')
    for test in dict.fromkeys([*references, *arms[0]['rows']]):
        for arm in arms:
            if test in arm['rows']:
                print(f"| {test} | fine-tuned, {arm['name']} | {_median(arm['rows'][test])} |")
        for name, e in references.get(test, {}).items():
            print(f'| {test} | {name} | {_median(e)} |')

    oracle_mm = np.nanmedian(references['new recordings of the known days'][
        'plane oracle (reference)'])
    mean_mm = np.nanmedian(references['the third day, uncalibrated']['training mean shape'])
    print('\n| input scaling | target | measured | met |\n|---|---|---|---|')
    for arm in arms:
        for name, value, met in _targets(arm, oracle_mm, mean_mm):
            print(f"| {arm['name']} | {name} | {value} | "
                  f"{'–' if met is None else ('yes' if met else 'no')} |")
    if len(arms) > 1:
        print('\nTukey HSD on the tip error between the input scalings (mm; alpha 0.05):')
        for test in ('new recordings of the known days', 'the third day, uncalibrated',
                     CALIBRATED):
            print_tukey({a['name']: a['rows'][test] for a in arms}, test)
    for arm in arms:
        if arm['fit'] is not None:
            report = load_fitted_fiber(arm['fit']['path']).fit
            print(f"{arm['name']}: twin fit chi2/n {report['chi2_per_n']} against the noise "
                  f"({report['chi2_per_n_start']} at the design), {report['frames']} frames, "
                  f"{arm['fit']['seconds']:.0f} s")
        for r in arm['calibrations']:
            print(f"{arm['name']}: calibrate {r.method}: held-out tail {r.before_mm:.1f} -> "
                  f'{r.after_mm:.1f} mm, known-day figure {r.known_mm}, recovered: '
                  f'{json.dumps(r.recovered)}'
                  + ('' if r.fine_tune is None else f'; fine-tune {r.fine_tune}'))
    return 0


CALIBRATED = 'the third day after calibrate (auto)'
WEIGHTS = 'the third day after calibrate --correction input+frame'


def _arm(args, spec: str, work: Path, paths: dict, known: dict, cal, x3, y3) -> dict:
    """Fine-tune with one input scaling ``[twin:]NORMALIZATION[:NOISE_FLOOR]``, export,
    calibrate; ``twin:`` fits the twin to the two days first and trains on it beside them."""
    twin = spec.startswith('twin:')
    norm, _, floor = spec.removeprefix('twin:').partition(':')
    name = ('fitted twin + 2 days, ' if twin else '') + f'{norm}' + (
        f', noise floor {floor}' if floor else '')
    tag = f'{"twin_" if twin else ""}{norm}_{floor}'
    run, tuned = work / f'run_{tag}', work / f'tuned_{tag}.onnx'
    data, fit = [str(paths['train'])], None
    if twin:
        fiber = work / f'fiber_{tag}.yaml'
        t0 = time.perf_counter()
        assert edgefbg(['twin', 'fit', '--data', str(paths['train']), '-o', str(fiber),
                        '--quiet']) == 0
        fit = {'seconds': time.perf_counter() - t0, 'path': fiber}
        sessions = 4
        data = [f'sim:{fiber}', *data, '--sim-new-setups', '--sim-first-setup', '100',
                '--sim-setups', str(args.twin_setups), '--sim-sessions', str(sessions),
                '--sim-seconds', str(args.twin_seconds / sessions)]
    # --test: the known days' new recordings become the file's edgefbg.metrics (its
    # known-day figure, which calibrate's recovered verdict compares against)
    assert edgefbg(['train', '--data', *data, '--val', str(paths['val']),
                    '--test', str(paths['known']),
                    '--init-from', args.model, '--init-scaling', 'refit', '--max-minutes',
                    str(args.minutes), '--threads', str(args.threads), '--no-progress',
                    '--input-normalization', norm, *(['--input-noise-floor', floor] if floor
                                                     else []), '-o', str(run)]) == 0
    assert edgefbg(['export', str(run), '-o', str(tuned),
                    '--training-data', str(paths['train'])]) == 0
    model = ShapeModel(tuned)
    pred3 = model.predict(x3)
    calibrations, rows = [], {
        'new recordings of the known days': tip_errors(model.predict(known['spectra']),
                                                       known['points']),
        'the third day, uncalibrated': tip_errors(pred3, y3)}
    for test, correction in ((CALIBRATED, None), (WEIGHTS, 'input+frame'))[
            :2 if args.corrections_alone else 1]:
        out = work / f'calibrated_{norm}_{floor}_{correction is None}.onnx'
        cfg = CalibrationConfig(max_seconds=args.calibrate_seconds,
                                **({} if correction is None else {'correction': correction}))
        calibrations.append(calibrate_file(tuned, cal, out, 'day 3', cfg, progress=False,
                                           threads=args.threads))
        rows[test] = tip_errors(ShapeModel(out).predict(x3), y3)
    limits = ShapeLimits.from_metadata(model.metadata)
    score = InputScore.from_metadata(model.metadata)
    implausible = limits.check(pred3) != 0
    unlike = (score.score(x3) > score.threshold if score is not None
              else np.zeros(len(x3), bool))
    known_unlike = (score.score(known['spectra']) > score.threshold if score is not None
                    else np.zeros(len(known['spectra']), bool))
    return {'name': name, 'rows': rows, 'calibrations': calibrations, 'twin': twin, 'fit': fit,
            'implausible': implausible, 'unlike': unlike, 'known_unlike': known_unlike}


def _targets(arm: dict, oracle_mm: float, mean_mm: float) -> list[tuple[str, str, bool | None]]:
    """Issue 34's targets, each with its measured value, for one arm."""
    rows, implausible, unlike = arm['rows'], arm['implausible'], arm['unlike']
    err3 = rows['the third day, uncalibrated']
    flagged, bad = implausible | unlike, err3 > FLAG_ABOVE_MM
    known_mm = np.nanmedian(rows['new recordings of the known days'])
    cal_mm = np.nanmedian(rows[CALIBRATED])
    return [
        ('a new day, uncalibrated: not worse than the training mean shape',
         f'{np.nanmedian(err3):.1f} vs {mean_mm:.1f} mm', np.nanmedian(err3) <= mean_mm),
        (f'a new day, uncalibrated: >= 95 % of frames above {FLAG_ABOVE_MM:g} mm flagged',
         f'{100 * flagged[bad].mean():.1f} % of {bad.sum()} (of all frames: '
         f'{100 * implausible.mean():.1f} % implausible, not published; {100 * unlike.mean():.1f}'
         ' % above the input-score threshold)' if bad.any() else 'no frame above it',
         (not bad.any()) or flagged[bad].mean() >= 0.95),
        ('a new day after calibrate: <= 1.5x the known days',
         f'{cal_mm:.1f} vs {known_mm:.1f} mm ({cal_mm / known_mm:.2f}x)',
         cal_mm <= 1.5 * known_mm),
        ('new recordings of the known days: the input score quiet for >= 99 % of frames',
         f"{100 * (1 - arm['known_unlike'].mean()):.1f} %", arm['known_unlike'].mean() <= 0.01),
        ('new recordings of the known days: <= 1.5x the plane oracle',
         f'{known_mm:.1f} vs {oracle_mm:.1f} mm ({known_mm / oracle_mm:.2f}x)',
         known_mm <= 1.5 * oracle_mm),
        ('a model trained on a fitted twin: a new day <= 2x the known days',
         f'{np.nanmedian(err3):.1f} vs {known_mm:.1f} mm ({np.nanmedian(err3) / known_mm:.2f}x)'
         if arm['twin'] else 'not this arm', np.nanmedian(err3) <= 2 * known_mm
         if arm['twin'] else None)]


if __name__ == '__main__':
    raise SystemExit(main())
