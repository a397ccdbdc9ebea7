"""The Siamese arm of a model of the recent past against the same network trained plainly.

Issue "a model that reaches the references", item 4: the Siamese encoder + head ships only
where it is no worse than the same network trained plainly. Both arms are the ``--frames``
network of ``bench_temporal.py`` (a causal filter over the last frames' features, exported
with the state ``state_past``), continue the shipped model with ``bench_temporal``'s protocol
(same stream of fresh twin recordings, validation recordings, lr, epoch chosen on the
validation tip median) for the same wall time (``--minutes``): trained plainly (the Huber loss
on every frame of each chunk), and with the Eq. 2 loss of the shipped file's Siamese stages
(``train`` with ``model: siamese``, `tasks.SiameseSequenceTask`: each frame paired with a
partner; one Siamese arm per ``--siamese`` setting, ``ALPHA:GENUINE_FROM[:grad]``: the weight
of the contrastive term, where genuine partners come from, and whether the partner's forward
is backpropagated; the default is the shipped file's stage 2, ``0.6:other_setups``). Several
settings are the sweep of item 4's stage-2 choices. The test recordings are
``bench_temporal``'s, run through the exported files as ``infer`` runs them. Tip median (mean)
[mm] against the twin's noise-free markers, and Tukey's HSD on per-sample tip errors
(consecutive samples are correlated: the p-values are optimistic).

    .venv/bin/python benchmarks/bench_siamese_temporal.py [--minutes 12] [--frames 11]
        [--siamese 0.6:other_setups [0.3:other_setups 0.6:any 0.6:other_setups:grad ...]]
        [--quick]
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
    p.add_argument('--siamese', nargs='+', type=stage2, default=[stage2('0.6:other_setups')],
                   metavar='ALPHA:GENUINE_FROM[:grad]',
                   help="one Siamese arm per setting: Eq. 2's weight of the contrastive term, "
                        f"where genuine partners come from ({', '.join(GENUINE_FROM)}), and "
                        "':grad' to backpropagate through the partner too (default: the "
                        "shipped file's stage 2, 0.6:other_setups)")
    return bt.add_arm_options(p, 'bench_siamese_temporal', minutes=12.0, epochs=100)


def stage2(spec: str) -> tuple[float, str, bool]:
    """``ALPHA:GENUINE_FROM[:grad]`` -> (alpha, genuine_from, partner_grad)."""
    parts = spec.split(':')
    try:
        if (len(parts) not in (2, 3) or parts[1] not in GENUINE_FROM
                or parts[2:] not in ([], ['grad'])):
            raise ValueError
        return float(parts[0]), parts[1], len(parts) == 3
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'{spec!r}: expected ALPHA:GENUINE_FROM[:grad], GENUINE_FROM one of '
            f'{", ".join(GENUINE_FROM)}') from None


def arm_name(alpha: float, genuine_from: str, partner_grad: bool) -> str:
    """The table row of one Siamese setting."""
    return f'alpha {alpha:g}, {genuine_from}{", partner grad" if partner_grad else ""}'


def run_name(alpha: float, genuine_from: str, partner_grad: bool) -> str:
    """The run folder (under ``--out``) of one Siamese setting."""
    grad = '_partner_grad' if partner_grad else ''
    return f'siamese_temporal_alpha_{alpha:g}_{genuine_from}{grad}'


def main() -> int:
    args = parser().parse_args()
    t0 = time.time()
    val = bt.validation_set(args)
    frames = bt.with_frames(args.frames)

    def siamese(alpha: float, genuine_from: str, partner_grad: bool):
        def edit(config):
            frames(config)
            config.model = 'siamese'
            config.siamese = dataclasses.replace(config.siamese, alpha=alpha,
                                                 genuine_from=genuine_from,
                                                 partner_grad=partner_grad)
        return edit

    files = {'shipped (3 spectra)': Path(args.base),
             f'{args.frames} frames, plain': bt.train_arm(args, 'plain_temporal', val, frames)}
    runs = {f'{args.frames} frames, plain': 'plain_temporal'}
    for setting in args.siamese:
        name = f'{args.frames} frames, Siamese, {arm_name(*setting)}'
        runs[name] = run_name(*setting)
        files[name] = bt.train_arm(args, runs[name], val, siamese(*setting))
    errors = bt.column_errors(files, args.preset, args.quick)
    print(f'*{br.stamp()}; `bench_siamese_temporal.py --preset {args.preset} --minutes '
          f'{args.minutes:g} --epochs {args.epochs} --lr {args.lr:g} --frames {args.frames} '
          f'--threads {args.threads} --siamese '
          + ' '.join(f'{a:g}:{g}{":grad" if pg else ""}' for a, g, pg in args.siamese)
          + f'{" --quick" if args.quick else ""}`, {time.time() - t0:.0f} s.*\n')
    print('| model | ' + ' | '.join(bt.COLUMNS) + ' |')
    print('|---|' + '---:|' * len(bt.COLUMNS))
    for name in files:
        print(f'| {name} | ' + ' | '.join(bt.cells(errors, name)) + ' |')
    print()
    for name, run in runs.items():
        print(f'- training {name}: {bt.run_summary(Path(args.out), run)[0]}')
    bt.print_tukeys(errors, 'shipped (3 spectra)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
