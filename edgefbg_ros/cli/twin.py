"""``edgefbg twin fit``: fit the twin's fiber to recordings with mocap (docs/design.md §5a, §8).

edgefbg twin fit --data BAG|DATA.npz... -o FIBER.yaml [--preset paper] [--sensor N]
    [--frames N] [--evaluations N]

The file it writes is what ``edgefbg simulate --preset FIBER.yaml`` and ``edgefbg train --data
sim:FIBER.yaml`` simulate new lab days of. It prints the residual against the recordings'
noise (``chi2/n``: 1 is the noise) per recording.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.errors import ConfigError, DatasetError
from edgefbg_ros.sim import PRESETS
from edgefbg_ros.sim.fitted_fiber import save_fitted_fiber
from edgefbg_ros.sim.twin_fit import TwinFitConfig, fit_twin


def add_parser(subparsers) -> None:
    """Register ``twin`` and its ``fit``."""
    p = subparsers.add_parser('twin', help='the twin of your fiber: fit it to recordings',
                              description=__doc__.splitlines()[0])
    verbs = p.add_subparsers(dest='twin_verb', metavar='fit', required=True)
    f = verbs.add_parser('fit', help='fit the fiber constants to recordings with mocap')
    f.add_argument('--data', nargs='+', required=True, metavar='PATH',
                   help='bag directories or .npz data sets of one fiber, with mocap markers')
    f.add_argument('-o', '--output', required=True, metavar='FIBER.yaml')
    f.add_argument('--preset', default='paper', choices=sorted(PRESETS),
                   help='the instrument, optics and lab-day model to fit with (default paper)')
    f.add_argument('--sensor', type=int, default=None,
                   help='fit this sensor id of the data (needed when they hold several)')
    defaults = TwinFitConfig()
    f.add_argument('--frames', type=int, default=defaults.frames_per_recording,
                   help=f'frames of each recording in the fit (default '
                        f'{defaults.frames_per_recording})')
    f.add_argument('--evaluations', type=int, default=defaults.max_evaluations,
                   help=f'most least-squares evaluations (default {defaults.max_evaluations})')
    f.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags')
    f.add_argument('--quiet', action='store_true', help='only the result line')
    f.set_defaults(func=run)


def run(args) -> int:
    """Fit, write FIBER.yaml, print the residual per recording."""
    if not str(args.output).lower().endswith(('.yaml', '.yml')):
        raise ConfigError(f'{args.output}: the fitted fiber is a YAML file: name it FIBER.yaml')
    if args.frames < 10 or args.evaluations < 1:
        raise ConfigError('--frames must be at least 10 and --evaluations at least 1')
    kwargs = {} if args.tolerance_ms is None else {'tolerance_ms': args.tolerance_ms}
    ds = load_dataset(args.data, **kwargs)
    if args.sensor is not None:
        mine = np.flatnonzero(ds.sensor == args.sensor)
        if not len(mine):
            raise DatasetError(f'the data hold no samples of sensor {args.sensor} '
                               f'(sensors {np.unique(ds.sensor).tolist()})')
        ds = ds.subset(mine)
    config = TwinFitConfig(frames_per_recording=args.frames, max_evaluations=args.evaluations)
    say = None if args.quiet else (lambda text: print(f'twin fit: {text}', flush=True))
    fiber = fit_twin(ds, args.preset, config, progress=say)
    path = save_fitted_fiber(args.output, fiber)
    if not args.quiet:
        for rec in fiber.fit['recordings']:
            print(f'  setup {rec["setup"]} session {rec["session"]}: chi2/n '
                  f'{rec["chi2_per_n"]:.2f}, twist {rec["twist_deg"]:+.1f} deg, '
                  f'{rec["frames"]} frames')
    print(f'twin fit: chi2/n {fiber.fit["chi2_per_n"]:.2f} against the noise (1 = explained to '
          f'the noise; {fiber.fit["chi2_per_n_start"]:.1f} at the design) over '
          f'{len(fiber.fit["recordings"])} recording(s) -> {path}')
    return 0
