"""``edgefbg simulate``: simulate recordings of the digital twin (docs/design.md §8).

OUT ending in ``.npz`` is one data set (docs/design.md §5); anything else is a directory of rosbag2
MCAP calibration bags, one per session (docs/design.md §6).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.data.dataset.session_bags import write_calibration_bags
from edgefbg_ros.sim import PRESETS, simulate_dataset


def sim_override(text: str) -> tuple[str, object]:
    """``--set SECTION.FIELD=VALUE`` (or ``SECTION__FIELD``; a JSON value, else text)."""
    if '=' not in text:
        raise argparse.ArgumentTypeError(f'expected SECTION.FIELD=VALUE, got {text!r}')
    key, value = text.split('=', 1)
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def add_sim_set(parser: argparse.ArgumentParser, help: str) -> None:
    """``--sim-set SECTION.FIELD=VALUE``, repeatable, into ``args.sim_overrides``.

    The option by which a command that simulates recordings itself changes a constant.
    """
    parser.add_argument('--sim-set', dest='sim_overrides', action='append', type=sim_override,
                        default=[], metavar='SECTION.FIELD=VALUE', help=help)


def _output(text: str) -> Path:
    """``-o``: ``OUT.npz`` or a bag directory name; any other file suffix is refused.

    ``-o sim.txt`` would otherwise become a directory of bags named ``sim.txt``.
    """
    out = Path(text)
    if out.suffix and out.suffix != '.npz':
        raise argparse.ArgumentTypeError(
            f'{text}: ends in {out.suffix}; give OUT.npz for a data set or a directory name '
            'without a suffix for bags')
    if out.suffix != '.npz' and out.is_file():
        raise argparse.ArgumentTypeError(f'{text} is a file; bags need a directory')
    return out


def add_parser(subparsers) -> None:
    """Register ``simulate``."""
    p = subparsers.add_parser('simulate', help='simulate sessions of the digital twin',
                              description=__doc__.splitlines()[0])
    p.add_argument('--preset', default='paper', help=f'{" | ".join(PRESETS)} (default paper)')
    p.add_argument('--sessions', type=int, default=2, help='sessions per setup (default 2)')
    p.add_argument('--seconds', type=float, default=10.0, help='seconds per session')
    p.add_argument('--rate', type=float, default=100.0, help='frame rate in Hz (default 100)')
    p.add_argument('--setups', type=int, default=1, help='setups per sensor (default 1)')
    p.add_argument('--first-setup', type=int, default=0,
                   help='index of the first setup of each sensor')
    p.add_argument('--sensors', type=int, default=1,
                   help='number of sensors (physical fibers); setups nest in sensors (default 1)')
    p.add_argument('--first-sensor', type=int, default=0,
                   help='id of the first sensor; 0 is the preset\'s reference fiber')
    p.add_argument('--seed', type=int, default=0, help='session seed (default 0)')
    p.add_argument('--real-shapes', metavar='DIR|NAME', default=None,
                   help='drive the twin with real recorded shapes: label.txt[.gz] files, or a '
                        'recording shipped with the package (1606_3min_first, 1606_3min_second); '
                        'each recording gives every setup --sessions consecutive stretches of '
                        '--seconds')
    p.add_argument('--set', dest='overrides', action='append', type=sim_override, default=[],
                   metavar='SECTION.FIELD=VALUE', help='override a simulator constant')
    p.add_argument('-o', '--output', required=True, type=_output,
                   help='OUT.npz (one data set) or a directory name without suffix (bags)')
    p.set_defaults(func=run)


def run(args) -> int:
    """Simulate and write the data set or bags."""
    t0 = time.perf_counter()
    data = simulate_dataset(args.preset, sessions=args.sessions, seconds=args.seconds,
                            rate_hz=args.rate, seed=args.seed, setups=args.setups,
                            first_setup=args.first_setup, sensors=args.sensors,
                            first_sensor=args.first_sensor, real_shapes=args.real_shapes,
                            **dict(args.overrides))
    sim_s = time.perf_counter() - t0
    out = Path(args.output)
    if out.suffix == '.npz':
        save_dataset(out, data)
        what = str(out)
    else:
        paths = write_calibration_bags(out, data)
        what = f'{len(paths)} bag(s) under {out}'
    n = len(data['spectra'])
    print(f'simulated {n} samples ({args.preset}, {len(set(data["session"].tolist()))} '
          f'sessions, {args.sensors} sensor(s)) in {sim_s:.1f} s '
          f'({n / max(sim_s, 1e-9):.0f} samples/s) -> {what}')
    return 0
