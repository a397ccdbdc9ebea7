"""One long recording of a known setup, stretch by stretch, against the classical method.

Issue "a model that reaches the references", targets table: on a 60-s recording of a known
setup a model is to reach at most 0.5x the classical mode-field method's tip median, with no
10-s stretch above the classical method's. The headline table (``bench_headline.py``) has
the whole recording's medians; this one splits it. The recording is the headline's (setup 0,
seed 7, ``--preset``, default the realistic ``paper``); the classical method is fitted as the
headline fits it (recordings with mocap of the known setups 0-23, 2 x 2 s, seed 31); the
reference row is ``bench_references``' prior-aware linear map fed the planes an efficient
estimator reads from 3 spectra (it reads the twin's truth; its own draw of the same setup,
seed and recording, every ``--reference-stride``-th frame); each
``--models`` file runs as ``evaluate`` runs it (a model of the recent past frame by frame in
stamp order). Tip errors against the twin's noise-free markers, median per stretch [mm], and
each stretch's ratio to the classical method. Prints a stamped markdown table.

    .venv/bin/python benchmarks/bench_long_recording.py [--seconds 60] [--stretch 10]
        [--models shipped=models/edgefbg_siamese.onnx NAME=FILE.onnx ...]
        [--reference-stride 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_references as br  # noqa: E402
from bench_tables import as_dataset, named_models  # noqa: E402

from edgefbg_ros.baselines import fit_baseline  # noqa: E402
from edgefbg_ros.contract import SHIPPED_MODEL  # noqa: E402
from edgefbg_ros.evaluate import references as ref  # noqa: E402
from edgefbg_ros.runtime.onnx_model import ShapeModel  # noqa: E402
from edgefbg_ros.sim import simulate_dataset  # noqa: E402
from edgefbg_ros.sim.presets import get_preset  # noqa: E402
from edgefbg_ros.sim.shapes import markers_from_kappa  # noqa: E402
from edgefbg_ros.sim.twin import Twin  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLASSICAL = 'classical mode-field'
REFERENCE = 'reference: prior-aware linear, planes from 3 spectra (CRB noise)'


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--models', nargs='+', default=[f'shipped={REPO / SHIPPED_MODEL}'])
    p.add_argument('--preset', default='paper')
    p.add_argument('--seconds', type=float, default=60.0)
    p.add_argument('--stretch', type=float, default=10.0, help='seconds per stretch')
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--reference-stride', type=int, default=10,
                   help='the reference row scores every n-th frame (0: no reference row)')
    return p


def stretch_medians(err_mm: np.ndarray, t_s: np.ndarray, stretch_s: float, n: int
                    ) -> list[float]:
    """The tip median of each of the ``n`` stretches of ``stretch_s`` (``t_s``: each
    sample's seconds since the recording's start; the last stretch takes the rest)."""
    which = np.minimum((t_s // stretch_s).astype(int), n - 1)
    return [float(np.median(err_mm[which == k])) for k in range(n)]


def reference_errors(preset: str, seconds: float, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Tip errors [mm] of the prior-aware linear reference (planes from 3 spectra, Cramér-Rao
    noise; `bench_references`) on the same setup, seed and recording, every ``stride``-th
    frame, and each scored frame's seconds. Reads the twin's truth: a reference, no bound."""
    twin = Twin(get_preset(preset))
    fields, rec = ref.training_fields(twin)
    maps, _ = ref.fit_plane_maps(twin, fields, rec, candidates=ref.NONLINEAR_CANDIDATES[:1])
    run = br.Run(0, 7, 0, seconds, None, stride)
    session, state, plan = br.recording(twin, run, grid=5)
    info = ref.Fisher(twin, session, state, ref.plane_basis(twin), plan)
    planes, _ = info.window_estimates(3, 0, np.random.default_rng(0))
    truth = markers_from_kappa(state.kappa[plan.ends], twin.cfg.fiber, twin.cfg.mocap)[0]
    return (ref.tip_errors(twin, maps[br.ORACLES[1]](planes), truth),
            np.asarray(plan.ends) / ref.RATE_HZ)


def main() -> int:
    args = parser().parse_args()
    t0 = time.perf_counter()
    d = simulate_dataset(args.preset, sessions=1, seconds=args.seconds, seed=7)
    known = simulate_dataset(args.preset, sessions=2, seconds=2.0, seed=31, setups=24)
    truth, stamps = d['truth_points'], np.asarray(d['stamp_ns'])
    keys = np.stack([d['setup'], d['session']], axis=1)
    preds = {CLASSICAL: fit_baseline('modefield', as_dataset(known, 'bench_long_recording'))
             .predict(d['spectra'])}
    for name, path in named_models(args.models).items():
        model = ShapeModel(path, intra_op_threads=args.threads)
        preds[f'{name} ({model.model_id})'] = model.predict_recordings(
            d['spectra'], keys, stamps)[..., :3]
    errs = {k: 1e3 * np.linalg.norm(p[:, -1] - truth[:, -1], axis=-1) for k, p in preds.items()}
    t_s = (stamps - stamps.min()) * 1e-9
    n = max(1, int(round(args.seconds / args.stretch)))
    rows = {k: stretch_medians(e, t_s, args.stretch, n) for k, e in errs.items()}
    if args.reference_stride > 0:
        err, t_ref = reference_errors(args.preset, args.seconds, args.reference_stride)
        errs[REFERENCE], rows[REFERENCE] = err, stretch_medians(err, t_ref, args.stretch, n)
    print(f'\n*{br.stamp()}; `bench_long_recording.py --preset {args.preset} --seconds '
          f'{args.seconds:g} --stretch {args.stretch:g}`, {time.perf_counter() - t0:.0f} s*\n')
    heads = [f'{args.stretch * k:g}-{args.stretch * (k + 1):g} s' for k in range(n)]
    print('| row | whole | ' + ' | '.join(heads) + ' | stretches above classical |')
    print('|---|---:|' + '---:|' * n + '---:|')
    whole_c = float(np.median(errs[CLASSICAL]))
    for k, med in rows.items():
        whole = float(np.median(errs[k]))
        if k == CLASSICAL:
            cells, above = [f'{m:.1f}' for m in med], '–'
        else:
            cells = [f'{m:.1f} ({m / c:.2f}x)' for m, c in zip(med, rows[CLASSICAL])]
            above = str(sum(m > c for m, c in zip(med, rows[CLASSICAL])))
        ratio = '' if k == CLASSICAL else f' ({whole / whole_c:.2f}x)'
        print(f'| {k} | {whole:.1f}{ratio} | ' + ' | '.join(cells) + f' | {above} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
