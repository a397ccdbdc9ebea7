"""``edgefbg calibrate``: adapt a trained model to a new setup from a short recording.

::

    edgefbg calibrate --model M.onnx --data today.npz|BAG... -o today.onnx [--max-seconds 30]

The recording needs mocap markers. A per-bin gain and offset in front of the frozen network
and, for a model that predicts curvature along the fiber, a rotation of that curvature's
frame (the day's twist of the fiber in its tube) are fitted on the first part of it
(:mod:`edgefbg_ros.learn.calibrate.fit`); the last ``--holdout`` part gives the before/after
line and picks the best step. ``--correction bn`` (also) adapts the network's BatchNorm
statistics to the day's spectra, kept only where that lowers the tail's error; ``head``
re-trains the network's last dense layer after the others, kept likewise; ``weights`` (in
``auto``) a short fine-tune of every layer (pulled toward the shipped weights, within as many
seconds of compute as of recording, ``--compute-seconds``), kept only where it lowers the
tail by a quarter below the other corrections: a smaller gain on the tail was a loss on
another recording of the day on the twin (benchmarks/README.md).
Where the tail stays above 1.5x the model's known-day figure (its ``edgefbg.metrics``),
calibrate says the day did not recover, records so in the file, and ``infer`` warns while
serving it. Use at least 15 s (shorter was worse than none on the twin; a warning says so).
The tail is part of the calibration recording and flatters: judge the output on another
recording of the day. The output is a docs/design.md §4 model file with
``edgefbg.calibrated_on`` and ``edgefbg.base_model``, which ``infer`` and ``evaluate`` take
unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from edgefbg_ros.cli import add_model_io
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.learn.calibrate.corrections import AUTO, MIN_RECOMMENDED_S, Correction
from edgefbg_ros.learn.calibrate.fit import CalibrationConfig, calibrate_file


def add_parser(subparsers) -> None:
    """Register the ``calibrate`` verb."""
    p = subparsers.add_parser('calibrate', help='adapt a model to a new setup from a recording',
                              description=__doc__.split('\n\n')[0])
    add_model_io(p, '.npz data set(s) or bag directories of the new setup, with mocap')
    p.add_argument('--max-seconds', type=float, default=None,
                   help='use at most the first S seconds of the recording (default: all)')
    p.add_argument('--holdout', type=float, default=None,
                   help='tail fraction held out for the before/after line (default 0.2)')
    p.add_argument('--correction', default=None, metavar='WHAT',
                   help=f"'{AUTO}' (default: input, frame where the model predicts "
                   "curvature, weights where it beats them by a quarter) or a '+'-joined list of "
                   f"{[c.value for c in Correction]}: 'bn' BatchNorm statistics of the day's "
                   "spectra (kept where they help), 'input' per-bin gain and offset, 'frame' "
                   "rotation of the predicted curvature, 'head' the last dense layer re-trained, "
                   "'weights' every layer fine-tuned")
    p.add_argument('--compute-seconds', type=float, default=None, dest='compute_s',
                   help="wall-clock seconds the 'weights' fine-tune may take (default: the "
                   'seconds of recording used)')
    p.add_argument('--weights-margin', type=float, default=None, dest='weights_margin',
                   help="keep the 'weights' fine-tune only where it lowers the held-out tail by "
                   'this fraction below the other corrections (default 0.25)')
    p.add_argument('--steps', type=int, default=None, help='optimizer steps (default 300)')
    p.add_argument('--lr', type=float, default=None, help='Adam step size (default 0.01)')
    p.add_argument('--l2', type=float, default=None,
                   help='pull toward identity, added to the loss in mm (default 1e-3)')
    p.add_argument('--threads', type=int, default=1, help='torch threads (default 1)')
    p.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Calibrate and write the adapted model; exit 2 on bad input."""
    def fail(msg: str) -> int:
        print(f'edgefbg calibrate: error: {msg}', file=sys.stderr)
        return 2

    model = Path(args.model)
    if not model.is_file():
        return fail(f'--model {model}: no such file')
    if args.steps is not None and args.steps < 1:
        return fail(f'--steps must be >= 1, got {args.steps}')
    given = {k: getattr(args, k) for k in ('max_seconds', 'holdout', 'correction', 'steps',
                                           'lr', 'l2', 'compute_s', 'weights_margin')
             if getattr(args, k) is not None}
    try:
        cfg = dataclasses.replace(CalibrationConfig(), **given)
        ds = load_dataset(args.data, tolerance_ms=args.tolerance_ms)
    except (EdgefbgError, FileNotFoundError) as exc:
        return fail(str(exc))
    t0 = time.perf_counter()
    try:
        res = calibrate_file(model, ds, args.output, ' '.join(map(str, args.data)), cfg,
                             progress=not args.quiet, threads=max(args.threads, 1))
    except EdgefbgError as exc:
        return fail(str(exc))
    frame = ('' if res.frame_deg is None else
             ', frame rotated {:+.1f}° at the base, {:+.1f}° at the tip'.format(*res.frame_deg))
    bn = ('' if res.bn_tail_mm is None else
          f", BatchNorm statistics alone {res.bn_tail_mm:.2f} mm: "
          f"{'kept' if res.batchnorm is not None else 'not kept'}")
    head = ('' if res.head_best_step is None else
            f", last layer: {'kept' if res.head is not None else 'not kept'} "
            f'(best step {res.head_best_step})')
    weights = ('' if res.fine_tune is None else f', fine-tune of every layer: {res.fine_tune}'
               + ('' if res.weights_best_step is None else
                  f' (best step {res.weights_best_step} of {res.weights_steps})'))
    tail = (f'held-out tail tip median {res.before_mm:.2f} mm before -> {res.after_mm:.2f} mm '
            f'after (best step {res.best_step}{frame}{bn}{head}{weights})')
    if res.seconds < MIN_RECOMMENDED_S:
        print(f'edgefbg calibrate: warning: {res.seconds:.1f} s of recording; below '
              f'{MIN_RECOMMENDED_S:g} s a calibration was worse than none on the twin '
              '(models/README.md): record longer', file=sys.stderr)
    print(f'calibrated {model.name} ({res.method}) on {res.seconds:.1f} s '
          f'({res.fit_samples} samples fitted, {res.holdout_samples} held out) in '
          f'{time.perf_counter() - t0:.0f} s; {tail} -> {args.output}')
    print(_checks_line(res))
    if res.recovered is False:
        print(f'edgefbg calibrate: warning: the day did not recover: its held-out tail '
              f'{res.after_mm:.1f} mm is {res.after_mm / res.known_mm:.1f}x the model\'s '
              f'known-day figure {res.known_mm:.1f} mm (edgefbg.metrics; recovered: within '
              f'{cfg.recovered_factor:g}x). The file says so and infer warns while serving it; '
              'record more of the day and fine-tune on it (edgefbg train --init-from), '
              'judged on another recording of it',
              file=sys.stderr)
    return 0


def _checks_line(res) -> str:
    """The held-out tail's implausible shapes before/after and the day's input score."""
    def implausible(counts: dict) -> str:
        why = ', '.join(f'{k} {v}' for k, v in counts['by_reason'].items() if v)
        return f"{counts['n']}" + (f' ({why})' if why else '')
    line = (f'held-out shapes infer would refuse: {implausible(res.implausible_before)} before '
            f'-> {implausible(res.implausible_after)} after')
    s = res.input_score
    if s is None:
        return line + '; the base model carries no input score'
    return (line + f"; the day's input score under the base model: median {s['median']:.4g}, "
            f"{100 * s['above_threshold']:.1f} % of samples above its training threshold "
            f"{s['threshold']:.4g} (the adapted file knows the day)")
