"""A learned shape prior at the output against the spline between stations, at equal training
(issue 36 item 2).

Both arms continue the shipped model (``contract.SHIPPED_MODEL``) for ``--epochs`` each (at
most ``--minutes``; the training seconds of each are printed: equal epochs cost equal time
here, the prior adding one small matrix product and its fit before the first epoch, and unlike
a wall-time budget they do not depend on what else the machine runs) on the same stream of
fresh twin recordings, exactly as ``bench_temporal.py`` trains its 3-spectra arm (``edgefbg
train --data sim:PRESET``, the ``finetune`` preset's settings from the file at ``--lr``, epoch
chosen on the validation tip median):

- **spline**: the head predicts the curvature at the 9 stations, a natural spline carries it
  between them (the shipped decoder);
- **pca C**: the head predicts a code of ``C`` components fitted on the training shapes
  (``curvature.prior: pca``, ``integrator.PriorCurvatureDecoder``); it starts as the shipped
  head's output projected on the prior (``init_source.station_head_to_code``).

The test columns are ``bench_temporal.py``'s (never-seen sessions of the known setups, a 60-s
recording of setup 0, never-seen setups 24-29), each recording run through the exported file
as ``infer`` runs it. Tip median [mm] (mean) against the twin's noise-free markers, and Tukey's
HSD on per-sample tip errors (consecutive samples are correlated: the p-values are
optimistic). What the prior keeps of the training shapes (``result.json``'s ``shape_prior``)
is printed beside it.

    .venv/bin/python benchmarks/bench_prior.py [--epochs 5] [--components 8 12] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_references as br  # noqa: E402
from bench_temporal import (  # noqa: E402
    COLUMNS,
    add_arm_options,
    cells,
    column_errors,
    print_tukeys,
    run_summary,
    train_arm,
    validation_set,
)

SHIPPED = 'shipped (spline)'


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--components', type=int, nargs='+', default=[8],
                   help='code lengths of the prior arms')
    return add_arm_options(p, 'bench_prior', minutes=30.0, epochs=5)


def main() -> int:
    args = parser().parse_args()
    t0 = time.time()
    out, val = Path(args.out), validation_set(args)
    files = {SHIPPED: Path(args.base), 'spline, continued': train_arm(args, 'spline', val)}
    runs = {'spline, continued': 'spline'}
    for c in args.components:
        def prior(config, c=c):
            config.curvature = dataclasses.replace(config.curvature, prior='pca', components=c)
        name = f'pca {c}, continued'
        files[name], runs[name] = train_arm(args, f'pca{c}', val, prior), f'pca{c}'
    errors = column_errors(files, args.preset, args.quick)

    print(f'*{br.stamp()}; `bench_prior.py --preset {args.preset} --epochs {args.epochs} '
          f'--minutes {args.minutes:g} --lr {args.lr:g} --components '
          f'{" ".join(map(str, args.components))}{" --quick" if args.quick else ""}`, '
          f'{time.time() - t0:.0f} s.*\n')
    print('| model | ' + ' | '.join(COLUMNS) + ' |')
    print('|---|' + '---:|' * len(COLUMNS))
    for name in files:
        print(f'| {name} | ' + ' | '.join(cells(errors, name)) + ' |')
    print()
    for name, run in runs.items():
        summary, info = run_summary(out, run)
        prior = info.get('shape_prior')
        kept = (f'; the prior keeps {100 * prior["explained"]:.3f} % of the training shapes\' '
                f'variance (markers\' metric), fields fitted to {prior["field_fit_rms_mm"]:.2f} '
                f'mm RMS on {prior["shapes"]} shapes' if prior else '')
        print(f'- {name}: {summary}{kept}')
    print_tukeys(errors, SHIPPED)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
