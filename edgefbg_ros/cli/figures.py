"""``edgefbg figures``: PNGs of the twin's spectra (straight vs bent) and of its 3-D shapes."""

from __future__ import annotations

from edgefbg_ros.sim import PRESETS
from edgefbg_ros.sim.figures import render_all


def add_parser(subparsers) -> None:
    """Register ``figures``."""
    p = subparsers.add_parser('figures', help='render figures of the digital twin',
                              description=__doc__.splitlines()[0])
    p.add_argument('-o', '--output', required=True, help='output directory')
    p.add_argument('--preset', default='paper', help=f'{" | ".join(PRESETS)} (default paper)')
    p.set_defaults(func=run)


def run(args) -> int:
    """Render the figures."""
    for path in render_all(args.output, args.preset):
        print(path)
    return 0
