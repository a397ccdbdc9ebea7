"""New-setup error against calibration length (issue 13 item 2; docs/design.md §8 calibrate).

For each never-seen setup of the ``--preset`` twin (default ``paper``; ``smooth`` is the motion
the shipped models were trained on) (``--new-setups``: indices the models' data
never held; the shipped model has setups 0–23), two recordings are simulated with different
seeds: a calibration recording and a test recording. Each model is calibrated
(`edgefbg_ros.learn.calibrate.fit`, once per ``--corrections`` entry) on the first L seconds of
the calibration recording (its last ``holdout`` part picks the best step), written as
`edgefbg calibrate` writes it, and scored (onnxruntime) on the whole test recording; L = 0 is
the model itself. The classical mode-field method is scored on the same test, fitted (a) on
recordings of the known setups (``--known-setups``, what the models saw) and (b) on the same
L seconds of the new setup (the classical per-day calibration). Tukey HSD (per-sample tip
errors; consecutive samples are correlated, so p-values are optimistic) compares the 30-s
rows; a per-setup table with a Wilcoxon test over the setups compares them setup by setup
(``bench_tables.print_by_setup``). Prints a markdown table; the benchmark reads no ``truth_`` key.

    .venv/bin/python benchmarks/bench_transfer.py [--new-setups 2] [--lengths 0 5 15 30 60]
        [--corrections auto bn frame+input] [--steps 60] [--batch 16] [--lr 0.01]
        [--test-seconds 10] [--models [NAME=]models/edgefbg_cnn.onnx ...]

The first study of the corrections (2026-12-17, the 24-setup CNN ``edgefbg_cnn@e2c12f2d36da``
on setups 24–26) ran ``--known-setups 24 --known-sessions 2 --corrections bn frame+input
bn+frame+input input --steps 200 --batch 32 --threads 2``: 30 s with the default corrections
about halved the uncalibrated error and beat the classical method fitted on the same 30 s.
The figures, then and for the shipped model now: models/README.md, benchmarks/README.md and
docs/experiments/.
"""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import torch
from bench_tables import (
    as_dataset,
    named_models,
    print_by_setup,
    print_error_table,
    print_tukey,
    tip_errors,
)

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.cli.simulate import add_sim_set
from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.learn.calibrate.fit import (
    CalibrationConfig,
    CalibrationResult,
    calibrate,
    select_seconds,
)
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

REPO = Path(__file__).resolve().parents[1]


def recording_predict(path, d: dict) -> np.ndarray:
    """The points of model file ``path`` (onnxruntime) on the simulated recordings ``d``, run
    as ``evaluate`` runs them (a model of the recent past frame by frame along each)."""
    keys = np.stack([d['setup'], d['session']], axis=1)
    packed = ShapeModel(path, intra_op_threads=1).predict_recordings(d['spectra'], keys,
                                                                     d['stamp_ns'])
    return packed[..., :3]


def calibrated_predict(base: onnx.ModelProto, result: CalibrationResult, d: dict) -> np.ndarray:
    """The adapted model file's output on ``d``, as `edgefbg calibrate` writes it."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'adapted.onnx'
        onnx.save(result.adapted(base), str(path))
        return recording_predict(path, d)


def parser() -> argparse.ArgumentParser:
    """This benchmark's options (bench_new_day.py reuses them)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--models', nargs='+', default=[f'shipped={REPO / SHIPPED_MODEL}'])
    ap.add_argument('--new-setups', nargs='+', type=int, default=[24])
    ap.add_argument('--lengths', nargs='+', type=float, default=[0, 5, 15, 30, 60])
    ap.add_argument('--corrections', nargs='+', default=['auto'],
                    help="what calibrate fits ('auto', or e.g. bn, frame+input); one row per "
                    'model and correction')
    ap.add_argument('--steps', type=int, default=200)
    ap.add_argument('--batch', type=int, default=32)
    ap.add_argument('--lr', type=float, default=CalibrationConfig.lr)
    ap.add_argument('--test-seconds', type=float, default=10.0)
    ap.add_argument('--known-sessions', type=int, default=2,
                    help='sessions per known setup for the classical fit (a), 2 s each')
    ap.add_argument('--known-setups', type=int, default=24,
                    help='the known setups 0..N-1 (those the models were trained on; default 24, '
                    'the shipped model\'s; 2 for the models before 84b6e34)')
    add_sim_set(ap, "the new day's recordings (calibration and test) with this simulator "
                    'constant changed, e.g. a noisier spectrometer; the known setups keep the '
                    "preset's")
    ap.add_argument('--preset', default='paper',
                    help="the twin preset of every recording (default paper; 'smooth': the "
                    "shipped models' training motion)")
    ap.add_argument('--threads', type=int, default=1)
    return ap


def transfer_errors(args: argparse.Namespace) -> tuple[dict[str, dict[float, list]],
                                                       dict[str, list[str]]]:
    """Per-sample tip errors by row and length, and each model's row names."""
    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    cal_len = max(args.lengths)
    known = as_dataset(simulate_dataset(args.preset, sessions=args.known_sessions, seconds=2.0,
                                        seed=31, setups=args.known_setups), 'bench_transfer')
    classical_known = fit_baseline('modefield', known)
    models = named_models(args.models)
    names, args.models = list(models), list(models.values())
    rows = {name: [f'{name} + {c}' for c in args.corrections] for name in names}
    errs: dict[str, dict[float, list]] = {
        k: {L: [] for L in args.lengths}
        for k in sum(rows.values(), []) + ['classical (a)', 'classical (b)']}
    day = dict(args.sim_overrides)
    for u in args.new_setups:
        cal = as_dataset(simulate_dataset(args.preset, sessions=1, seconds=cal_len / 0.8 + 1,
                                          seed=41, first_setup=u, **day), 'bench_transfer')
        test = simulate_dataset(args.preset, sessions=1, seconds=args.test_seconds, seed=42,
                                first_setup=u, **day)
        a = tip_errors(classical_known.predict(test['spectra']), test['points'])
        for L in args.lengths:
            errs['classical (a)'][L].append(a)
            if L > 0:
                idx, _ = select_seconds(cal, L / 0.8)
                own = fit_baseline('modefield', cal.subset(np.sort(idx)))
                errs['classical (b)'][L].append(tip_errors(own.predict(test['spectra']),
                                                           test['points']))
        for path, name in zip(args.models, names):
            base = onnx.load(path)
            plain = tip_errors(recording_predict(path, test), test['points'])
            for row, corr in zip(rows[name], args.corrections):
                for L in args.lengths:
                    if L == 0:
                        errs[row][L].append(plain)
                        continue
                    # L seconds fit, then the held-out 20 % after them (max_seconds counts both)
                    cfg = dataclasses.replace(CalibrationConfig(), max_seconds=L / 0.8,
                                              steps=args.steps, batch=args.batch,
                                              lr=args.lr, eval_every=max(args.steps // 6, 1),
                                              correction=corr)
                    res = calibrate(base, cal, cfg, progress=False)
                    pred = calibrated_predict(base, res, test)
                    fitted = ('' if res.frame_deg is None else
                              ', frame {:+.1f}° base {:+.1f}° tip'.format(*res.frame_deg))
                    if res.head_best_step is not None:
                        fitted += f', head best step {res.head_best_step}'
                    print(f'setup {u} {row} ({res.method}) L={L:g}s: held-out tail '
                          f'{res.before_mm:.1f} -> {res.after_mm:.1f} mm, best step '
                          f'{res.best_step}{fitted}, '
                          f'{time.perf_counter() - t_start:.0f} s', flush=True)
                    errs[row][L].append(tip_errors(pred, test['points']))
    return errs, rows


def main():
    args = parser().parse_args()
    t_start = time.perf_counter()
    errs, rows = transfer_errors(args)
    names = list(rows)
    changed = ''.join(f', {k}={v}' for k, v in args.sim_overrides)
    print(f'\nNew setups {args.new_setups}: test recording {args.test_seconds:g} s each '
          f'(seed 42), calibration recording seed 41{changed}; calibration {args.steps} '
          f'steps x batch {args.batch}. Tip error median [mm] (mean):\n')
    print_error_table(errs, args.lengths, 's')
    if 30.0 in args.lengths:
        per_setup = {f'{k} 30 s': errs[k][30.0] for k in errs if errs[k][30.0]}
        per_setup |= {f'{name} 0 s': errs[rows[name][0]][0.0] for name in names
                      if 0.0 in args.lengths}
        print('\nTukey HSD on the tip error (A - B, mm; alpha 0.05):')
        print_tukey({k: np.concatenate(v) for k, v in per_setup.items()})
        print_by_setup(args.new_setups, per_setup, 'New setups')
    print(f'\nwall {time.perf_counter() - t_start:.0f} s')


if __name__ == '__main__':
    main()
