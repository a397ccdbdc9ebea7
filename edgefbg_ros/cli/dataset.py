"""``edgefbg dataset``: build a data set from bags, split it, describe it (docs/design.md §5, §8).

edgefbg dataset build BAG... -o data.npz [--tolerance-ms T] [--unlabeled]
    [--base-xyz X Y Z --base-rpy R P Y | --base-pose-topic TOPIC]
edgefbg dataset split DATA --kind random|sessions|setups --seed N -o DIR
edgefbg dataset info DATA
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.data.dataset.mocap import MocapOptions
from edgefbg_ros.data.dataset.pairing import dataset_from_bags
from edgefbg_ros.data.dataset.splits import split_indices


def _build(args) -> int:
    mocap = MocapOptions(base_xyz=args.base_xyz, base_rpy=args.base_rpy,
                         base_pose_topic=args.base_pose_topic, unlabeled=args.unlabeled)
    arrays, report = dataset_from_bags(args.bags, tolerance_ms=args.tolerance_ms, mocap=mocap)
    print(report.summary())
    path = save_dataset(args.output, arrays)
    print(f'wrote {path} ({report.paired} samples)')
    if args.report:
        Path(args.report).write_text(json.dumps(report.to_dict(), indent=2) + '\n', 'utf8')
    return 0


def _split(args) -> int:
    ds = load_dataset(args.data, with_truth=True)
    split = split_indices(ds, args.kind, seed=args.seed, fractions=tuple(args.fractions))
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    parent = ds.hash
    for name, idx in split.parts().items():
        part = ds.subset(idx)
        groups = sorted({(int(a), int(b)) for a, b in zip(part.setup, part.session)})
        part.meta = {'split': {'kind': args.kind, 'seed': args.seed, 'part': name,
                               'fractions': list(args.fractions), 'parent_hash': parent,
                               'setup_session': groups},
                     'parent': ds.meta}
        if len(part) == 0:
            print(f'{name}: empty, not written')
            continue
        path = save_dataset(out / f'{name}.npz', part)
        print(f'{name + ":":6s} {len(part):7d} samples, {len(groups)} session(s) -> {path}')
    return 0


def _info(args) -> int:
    ds = load_dataset(args.data, with_truth=True)
    n = len(ds)
    finite = np.isfinite(ds.points).all(axis=2)
    span_s = (int(ds.stamp_ns.max()) - int(ds.stamp_ns.min())) / 1e9
    steps = np.diff(np.sort(ds.stamp_ns)) / 1e9
    rate = 1.0 / float(np.median(steps)) if len(steps) and np.median(steps) > 0 else 0.0
    print(f'samples      {n}')
    print(f'hash         {ds.hash}')
    print(f'time span    {span_s:.3f} s, median rate {rate:.1f} Hz')
    for key in ('sensor', 'setup', 'session'):
        ids, counts = np.unique(getattr(ds, key), return_counts=True)
        listing = ', '.join(f'{i}:{c}' for i, c in zip(ids.tolist(), counts.tolist()))
        print(f'{key + "s":12s} {len(ids)} ({listing})')
    print(f'spectra      counts {ds.spectra.min():.1f} .. {ds.spectra.max():.1f}')
    print(f'markers lost {1 - finite.mean():.2%} ({int((~finite).sum())} of {finite.size})')
    tip = np.linalg.norm(ds.points[:, -1][finite[:, -1]], axis=-1) * 1000
    if tip.size:
        print(f'tip distance {np.median(tip):.1f} mm median from the base')
    if ds.truth:
        print(f'truth keys   {sorted(ds.truth)}')
    print(f'meta         {json.dumps(ds.meta, sort_keys=True)[:400]}')
    return 0


def add_parser(subparsers) -> None:
    """Register ``edgefbg dataset`` and its sub-verbs."""
    p = subparsers.add_parser('dataset', help='data set tools: build from bags, split, info',
                              description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest='dataset_verb', metavar='ACTION', required=True)

    b = sub.add_parser('build', help='pair spectra with mocap in bags -> data set .npz')
    b.add_argument('bags', nargs='+', metavar='BAG', help='bag directories (or .mcap files)')
    b.add_argument('-o', '--output', required=True, help='output data set .npz')
    b.add_argument('--tolerance-ms', type=float, default=5.0,
                   help='max |stamp difference| spectra-mocap (default 5 ms)')
    b.add_argument('--report', help='also write the pairing report as JSON here')
    m = b.add_argument_group(
        "a lab's mocap", 'markers not as the contract has them (21 ordered, in fbg_base): '
        'move them to fbg_base and/or order them along the fiber (docs/design.md §5)')
    m.add_argument('--base-xyz', type=float, nargs=3, metavar=('X', 'Y', 'Z'),
                   help="position (m) of fbg_base in the markers' frame (default 0 0 0 "
                        'when --base-rpy is given)')
    m.add_argument('--base-rpy', type=float, nargs=3, metavar=('R', 'P', 'Y'),
                   help="orientation (rad; roll, pitch, yaw about fixed x, y, z as tf2) of "
                        "fbg_base in the markers' frame (default 0 0 0 when --base-xyz is "
                        'given)')
    m.add_argument('--base-pose-topic', metavar='TOPIC',
                   help='geometry_msgs/PoseStamped topic with the pose of fbg_base (a base '
                        'rigid body) in the markers\' frame, paired by stamp like the markers')
    m.add_argument('--unlabeled', action='store_true',
                   help='the markers are unordered (any number): order them along the fiber '
                        'from the base; lost ones NaN, frames with ambiguous or off-spacing '
                        'markers refused and counted')
    b.set_defaults(func=_build)

    s = sub.add_parser('split', help='train/val/test .npz by random, sessions or setups')
    s.add_argument('data', nargs='+', metavar='DATA', help='.npz, directory or bag(s)')
    s.add_argument('--kind', choices=['random', 'sessions', 'setups'], default='random')
    s.add_argument('--seed', type=int, default=0)
    s.add_argument('--fractions', type=float, nargs=3, default=[0.8, 0.1, 0.1],
                   metavar=('TRAIN', 'VAL', 'TEST'))
    s.add_argument('-o', '--output', required=True, help='directory for train/val/test.npz')
    s.set_defaults(func=_split)

    i = sub.add_parser('info', help='describe a data set')
    i.add_argument('data', nargs='+', metavar='DATA', help='.npz, directory or bag(s)')
    i.set_defaults(func=_info)

