"""How much a stream-trained model memorizes: its error on recordings it trained on against
never-seen recordings of the same setups and motion prior (issue 15's "sessions / random").

A random split of time-correlated samples puts test frames 10 ms from training frames, so on
a fixed data set it measures (nearly) the error on the training recordings; issue 15 asks the
never-seen-sessions error to be ≤ 2x that. A model trained on ``--data sim:PRESET`` sees each
recording once, so the question becomes: is it any better on the recordings it trained on?
This benchmark rebuilds one epoch's training recordings from the model's own
``edgefbg.trained_on`` (``train_source``: preset, seeds, setups, overrides) and the same draw
with other session seeds (same setups, same prior), and reports both tip errors and their
ratio. ``--epoch`` must not exceed the exported state's best epoch (later epochs it never
saw); epoch 1 is always safe. Reads no ``truth_`` key.

    .venv/bin/python benchmarks/bench_memorization.py [--model models/edgefbg_cnn.onnx]
        [--epoch 27] [--other-seed 9100]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from bench_tables import tip_errors

from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.evaluate.method_comparison import tukey_table
from edgefbg_ros.evaluate.predictors import predict
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim.recordings import EpochRecordings

REPO = Path(__file__).resolve().parents[1]


def stream_of(model: ShapeModel, seed: int | None = None) -> tuple[EpochRecordings, int]:
    """The training stream that ``model``'s ``trained_on`` names and its number of epochs
    (session seeds from ``seed`` instead, where given)."""
    src = json.loads(model.metadata['trained_on']).get('train_source')
    try:
        return EpochRecordings.described(src or {}, seed)
    except ValueError:
        raise SystemExit(f'{model.path.name} was not trained on a sim: stream '
                         f'(trained_on: {model.metadata["trained_on"][:120]})') from None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--model', default=str(REPO / SHIPPED_MODEL))
    ap.add_argument('--epoch', type=int, default=1,
                    help="the training epoch whose recordings are rebuilt (<= the model's best)")
    ap.add_argument('--other-seed', type=int, default=9100,
                    help='session seed of the never-seen draw (its epoch uses seed + epoch - 1)')
    args = ap.parse_args()
    t0 = time.perf_counter()
    model = ShapeModel(args.model)
    (seen_stream, epochs), (other, _) = stream_of(model), stream_of(model, args.other_seed)
    if not 1 <= args.epoch <= epochs:
        raise SystemExit(f'--epoch {args.epoch}: the model trained {epochs} epochs')
    if other.seed + args.epoch - 1 in seen_stream.seeds(epochs):
        raise SystemExit(f'--other-seed {args.other_seed}: epoch {args.epoch} would draw a '
                         f'training seed ({seen_stream.seed}..{seen_stream.seed + epochs - 1})')
    errs = {}
    for name, stream in (('trained on', seen_stream), ('never seen', other)):
        ds = stream(args.epoch)
        errs[name] = tip_errors(predict(model, ds.spectra), ds.points)
    a, b = errs['trained on'], errs['never seen']
    print(f'{Path(args.model).name}: epoch {args.epoch} of its stream (seed '
          f'{seen_stream.seed + args.epoch - 1}) against the same setups with seed '
          f'{other.seed + args.epoch - 1}; {len(a)} samples each. Tip median (mean) [mm]:\n')
    print('| recordings | tip median (mean) |')
    print('|---|---:|')
    for name, e in errs.items():
        print(f'| {name} | {np.nanmedian(e):.1f} ({np.nanmean(e):.1f}) |')
    r = tukey_table({'never seen': b, 'trained on': a})[0]
    print(f'\nratio never seen / trained on (medians): {np.nanmedian(b) / np.nanmedian(a):.2f}x; '
          f"Tukey {r['mean_diff_mm']:+.1f} [{r['ci_low_mm']:+.1f}, {r['ci_high_mm']:+.1f}] mm, "
          f"p = {r['pvalue']:.2g}\nwall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == '__main__':
    sys.exit(main())
