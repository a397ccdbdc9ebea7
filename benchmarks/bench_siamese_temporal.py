"""The Siamese arm of a model of the recent past against the same network trained plainly.

Issue "a model that reaches the references", item 4: the Siamese encoder + head ships only
where it is no worse than the same network trained plainly. Both arms are the ``--frames``
network of ``bench_temporal.py`` (a causal filter over the last frames' features, exported
with the state ``state_past``), continue the shipped model with ``bench_temporal``'s protocol
(same stream of fresh twin recordings, validation recordings, lr, epoch chosen on the
validation tip median) for the same wall time (``--minutes``): trained plainly (the Huber loss
on every frame of each chunk), and with the Eq. 2 loss of the shipped file's Siamese stages
(``train`` with ``model: siamese``, `tasks.SiameseSequenceTask`: each frame paired with a
partner, genuine partners from other setups, ``--alpha``, the partner's forward without
gradient). The test recordings are ``bench_temporal``'s, run through the exported files as
``infer`` runs them. Tip median (mean) [mm] against the twin's noise-free markers, and Tukey's
HSD on per-sample tip errors (consecutive samples are correlated: the p-values are
optimistic).

    .venv/bin/python benchmarks/bench_siamese_temporal.py [--minutes 12] [--frames 11]
        [--alpha 0.6] [--genuine-from other_setups] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_references as br  # noqa: E402
import bench_temporal as bt  # noqa: E402

from edgefbg_ros.learn.train_config import GENUINE_FROM  # noqa: E402


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--frames', type=int, default=11, help='frames of both arms')
    p.add_argument('--alpha', type=float, default=0.6, help='Eq. 2 weight of the contrastive term')
    p.add_argument('--genuine-from', default='other_setups', choices=GENUINE_FROM)
    p.add_argument('--partner-grad', action='store_true',
                   help="backpropagate through the partner too (default: its forward only)")
    return bt.add_arm_options(p, 'bench_siamese_temporal', minutes=12.0, epochs=100)


def main() -> int:
    args = parser().parse_args()
    t0 = time.time()
    val = bt.validation_set(args)
    frames = bt.with_frames(args.frames)

    def siamese(config):
        frames(config)
        config.model = 'siamese'
        config.siamese = dataclasses.replace(config.siamese, alpha=args.alpha,
                                             genuine_from=args.genuine_from,
                                             partner_grad=args.partner_grad)

    plain_name, siam_name = f'{args.frames} frames, plain', f'{args.frames} frames, Siamese'
    files = {'shipped (3 spectra)': Path(args.base),
             plain_name: bt.train_arm(args, 'plain_temporal', val, frames),
             siam_name: bt.train_arm(args, 'siamese_temporal', val, siamese)}
    errors = bt.column_errors(files, args.preset, args.quick)
    print(f'*{br.stamp()}; `bench_siamese_temporal.py --preset {args.preset} --minutes '
          f'{args.minutes:g} --epochs {args.epochs} --lr {args.lr:g} --frames {args.frames} '
          f'--alpha {args.alpha:g} --genuine-from {args.genuine_from}'
          f'{" --partner-grad" if args.partner_grad else ""}{" --quick" if args.quick else ""}'
          f'`, {time.time() - t0:.0f} s.*\n')
    print('| model | ' + ' | '.join(bt.COLUMNS) + ' |')
    print('|---|' + '---:|' * len(bt.COLUMNS))
    for name in files:
        print(f'| {name} | ' + ' | '.join(bt.cells(errors, name)) + ' |')
    print()
    for name in ('plain_temporal', 'siamese_temporal'):
        print(f'- training {name}: {bt.run_summary(Path(args.out), name)[0]}')
    bt.print_tukeys(errors, 'shipped (3 spectra)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
