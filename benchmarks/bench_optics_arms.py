"""The same shapes through different twins: each model scored on the spectra of its own twin.

Issue "a model that reaches the references", the row of 3x between-plane optics: whether a
model trained on a twin whose bend optics are stronger (``optics.bend_optics_scale``,
docs/physics.md §5) reads more of the shape than the same network trained on the cited
optics. Each ``--arm NAME=MODEL.onnx [SECTION.FIELD=VALUE ...]`` is a model file and the twin
settings of its recordings; every arm gets ``bench_headline``'s columns but the calibrated one
(never-seen sessions of the known setups, never-seen setups 24-35, a 60-s recording of setup
0, setup 0 driven by both whole vendored real recordings, the first column at twice the
read-out noise) of the ``--preset`` prior. The twin's seeds draw the shapes independently of
the optics, so the arms' recordings hold the same shapes frame for frame (checked: the run
stops where they do not) and differ by their spectra alone: the comparison is paired.

Prints a stamped markdown table of tip medians [mm] (IQR) against the noise-free markers,
Tukey's HSD on the per-sample errors per column, and, per pair of arms, the Wilcoxon
signed-rank test on the per-recording mean differences (consecutive samples are correlated;
a recording is one paired unit; the 60-s column's one recording is split into its six 10-s
stretches). The references of ``bench_headline`` (run it with ``--set``) are the rows to
read beside it: the spline plane oracle from the true planes does not depend on the optics.

    .venv/bin/python benchmarks/bench_optics_arms.py [--quick] [--preset paper]
        --arm "1x=A.onnx" --arm "3x=B.onnx" optics.bend_optics_scale=3
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from itertools import combinations
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_headline as bh  # noqa: E402
import bench_references as br  # noqa: E402
from bench_tables import print_tukey  # noqa: E402

from edgefbg_ros.cli.simulate import sim_override  # noqa: E402
from edgefbg_ros.evaluate.predictors import predict  # noqa: E402
from edgefbg_ros.runtime.onnx_model import ShapeModel  # noqa: E402

COLUMNS = tuple(c for c in bh.COLUMNS if c != bh.CALIBRATE)
STRETCH_NS = 10 * 10**9
"""The 60-s column's paired units: its 10-s stretches (``bench_long_recording``'s)."""


def arm_errors(model: ShapeModel, preset: str, quick: bool, overrides: dict
               ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{column: (tip errors mm, paired unit per sample, noise-free markers)}`` of one arm."""
    out = {}
    for col, (x, truth, rec, stamps) in bh.scored_sets(preset, quick, {}, overrides).items():
        unit = np.asarray(rec) if col != '60 s' else (stamps - stamps.min()) // STRETCH_NS
        unit = np.unique(unit.reshape(len(unit), -1), axis=0, return_inverse=True)[1]
        out[col] = (bh.tip(predict(model, x, recordings=rec, stamps=stamps), truth),
                    unit.ravel(), truth)
    return out


def paired(a: tuple, b: tuple) -> str:
    """Mean difference a - b [mm] and the Wilcoxon p over the paired units' mean differences."""
    units = np.unique(a[1])
    d = np.array([np.nanmean(a[0][a[1] == u]) - np.nanmean(b[0][b[1] == u]) for u in units])
    if len(d) < 6:
        return f'{np.nanmean(a[0] - b[0]):+.1f} mm ({len(d)} units: too few for a test)'
    p = wilcoxon(d).pvalue
    return (f'{np.nanmean(a[0] - b[0]):+.1f} mm, the first arm lower on {int(np.sum(d < 0))} of '
            f'{len(d)} units, Wilcoxon p = {p:.2g}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--arm', action='append', nargs='+', required=True,
                    metavar='NAME=MODEL.onnx [SECTION.FIELD=VALUE ...]',
                    help='a model file and the twin settings of its recordings, repeatable')
    ap.add_argument('--preset', default='paper', help='the shape prior (default paper)')
    ap.add_argument('--quick', action='store_true', help='small columns (development)')
    args = ap.parse_args()
    arms = {}
    for spec in args.arm:
        if '=' not in spec[0]:
            ap.error(f'--arm {spec[0]!r}: give NAME=MODEL.onnx first')
        name, path = spec[0].split('=', 1)
        if name in arms:
            ap.error(f'two arms named {name!r}')
        arms[name] = (path, dict(sim_override(s) for s in spec[1:]))
    t0, start = time.perf_counter(), br.stamp()
    errs, files = {}, []
    for name, (path, overrides) in arms.items():
        model = ShapeModel(path, intra_op_threads=2)
        errs[name] = arm_errors(model, args.preset, args.quick, overrides)
        twin = ', '.join(f'`{k}={v}`' for k, v in overrides.items()) or 'as preset'
        files.append(f'{name}: `{model.model_id}` on the twin {twin}')
        print(f'{name}: done, {time.perf_counter() - t0:.0f} s', file=sys.stderr, flush=True)
    first = next(iter(errs.values()))
    for name, cols in errs.items():
        for col in COLUMNS:
            if not np.allclose(cols[col][2], first[col][2], equal_nan=True):
                raise SystemExit(f'{col}: arm {name!r} scores other shapes than the first arm; '
                                 'its settings change the motion, not the optics only')
    print(f'\n*{start}; wall {time.perf_counter() - t0:.0f} s, load average at the end '
          f'{os.getloadavg()[0]:.1f}; preset `{args.preset}`*\n')
    print('Arms: ' + '; '.join(files) + '. Tip median [mm] (IQR), the same shapes in every '
          'row:\n')
    print('| arm | ' + ' | '.join(f'{c} (n={len(first[c][0])})' for c in COLUMNS) + ' |')
    print('|---|' + '---:|' * len(COLUMNS))
    for name, cols in errs.items():
        print(f'| {name} | ' + ' | '.join(bh.cell(cols[c][0]) for c in COLUMNS) + ' |')
    print('\nTukey HSD on the per-sample errors (optimistic: consecutive samples are '
          'correlated):\n')
    for col in COLUMNS:
        print_tukey({name: cols[col][0] for name, cols in errs.items()}, label=col)
    print('\nPaired, the same shapes (a − b, per-recording means):\n')
    for a, b in combinations(errs, 2):
        for col in COLUMNS:
            print(f'- {col}: {a} − {b}: {paired(errs[a][col], errs[b][col])}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
