"""A model of the recent past against the 3-spectra model at equal training time (issue 36 item 1).

Both arms continue the shipped model (``contract.SHIPPED_MODEL``) for ``--epochs`` each (at
most ``--minutes``; the wall time of each is printed) on the same stream of fresh twin
recordings (``edgefbg train --data sim:PRESET``, the ``finetune`` preset's settings from the
file at ``--lr``, epoch chosen on the validation tip median): the 3-spectra
network as it is, and the same network with a causal filter over the last ``--frames`` frames'
features (``edgefbg train --temporal-frames``; docs/design.md §4, exported with the state
``state_past``). Both are exported, and the test recordings run through the files the way
``infer`` runs them (``ShapeModel.predict_recordings``: each recording frame by frame in stamp
order, the state from zeros at its start). The 3-spectra continuation is also shown with the
node's low-pass (``--smooth-ms``, ``infer``'s ``smoothing_ms``), which needs no training.

Columns (realistic prior, preset ``paper``; recordings no training stream drew):
never-seen recordings of the known setups 0-23 (2 x 0.55 s, seed 7, the headline's first
column); a 60-s recording of setup 0 (seed 7); never-seen setups 24-29 (2 x 5 s, seed 4242).
Tip median [mm] (mean) against the twin's noise-free markers, and Tukey's HSD on per-sample
tip errors (consecutive samples are correlated: the p-values are optimistic). The per-frame
cost of the two files is timed after the training, batch 1, one thread, on an idle machine.

    .venv/bin/python benchmarks/bench_temporal.py [--minutes 15] [--frames 11] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_references as br  # noqa: E402
from bench_tables import as_dataset, print_tukey, tip_errors  # noqa: E402

from edgefbg_ros.cli import main as edgefbg  # noqa: E402
from edgefbg_ros.contract import SHIPPED_MODEL  # noqa: E402
from edgefbg_ros.data.dataset.load import save_dataset  # noqa: E402
from edgefbg_ros.evaluate.predictors import predict, smoothed  # noqa: E402
from edgefbg_ros.learn.init_source import config_from_source  # noqa: E402
from edgefbg_ros.learn.train_config import save_config  # noqa: E402
from edgefbg_ros.runtime.onnx_model import ShapeModel  # noqa: E402
from edgefbg_ros.runtime.recurrent import StreamStepper  # noqa: E402
from edgefbg_ros.runtime.smoothing import SmoothingConfig  # noqa: E402
from edgefbg_ros.sim import simulate_dataset  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ('sessions of known setups', '60 s, setup 0', 'new setups 24-29')


def add_arm_options(p: argparse.ArgumentParser, out: str, minutes: float,
                    epochs: int) -> argparse.ArgumentParser:
    """The options `train_arm` reads, on ``p`` (``out``: the default folder under runs/)."""
    p.add_argument('--minutes', type=float, default=minutes, help='most training minutes per arm')
    p.add_argument('--epochs', type=int, default=epochs, help='most training epochs per arm')
    p.add_argument('--lr', type=float, default=5e-5, help='learning rate of every arm')
    p.add_argument('--preset', default='paper', help='twin preset of training and tests')
    p.add_argument('--base', default=str(REPO / SHIPPED_MODEL), help='model every arm continues')
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--sim-sessions', type=int, default=10, help='recordings per setup, epoch')
    p.add_argument('--out', default=str(REPO / 'runs' / out))
    p.add_argument('--quick', action='store_true', help='a smoke run (minutes, few setups)')
    p.add_argument('--reuse', action='store_true',
                   help='an arm whose exported file is in --out already is not trained again '
                        '(a sweep resumed with more arms)')
    return p


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--frames', type=int, default=11, help='frames of the temporal arm')
    p.add_argument('--smooth-ms', type=float, default=30.0, help="infer's smoothing_ms")
    return add_arm_options(p, 'bench_temporal', minutes=20.0, epochs=6)


def test_sets(preset: str, quick: bool) -> dict[str, dict]:
    """The simulated recordings of each column (dicts of ``simulate_dataset``)."""
    return {
        COLUMNS[0]: simulate_dataset(preset, sessions=1 if quick else 2, seconds=0.55, seed=7,
                                     setups=4 if quick else 24),
        COLUMNS[1]: simulate_dataset(preset, sessions=1, seconds=5.0 if quick else 60.0,
                                     seed=7),
        COLUMNS[2]: simulate_dataset(preset, sessions=1 if quick else 2,
                                     seconds=2.0 if quick else 5.0, seed=4242,
                                     setups=2 if quick else 6, first_setup=24),
    }


def train_arm(args, name: str, val: Path, edit=None) -> Path:
    """Train one arm from ``--base`` (its configuration changed by ``edit``); the exported file.

    ``args``: the options of `add_arm_options`.
    """
    out = Path(args.out)
    onnx_path = out / f'{name}.onnx'
    if args.reuse and onnx_path.is_file() and (out / name / 'result.json').is_file():
        print(f'{name}: reusing {onnx_path}', file=sys.stderr)
        return onnx_path
    config, _ = config_from_source(args.base)
    config.select_on = 'tip_median'
    config.optim.lr = args.lr
    if edit is not None:
        edit(config)
    cfg_path = save_config(config, out / f'{name}.yaml')
    run = out / name
    setups = 4 if args.quick else 24
    code = edgefbg(['train', '--data', f'sim:{args.preset}', '--sim-setups', str(setups),
                    '--sim-sessions', str(args.sim_sessions), '--sim-seconds', '0.55',
                    '--sim-seed', '6500', '--val', str(val), '--config', str(cfg_path),
                    '--init-from', args.base, '--max-minutes', str(args.minutes),
                    '--epochs', str(args.epochs),
                    '--threads', str(args.threads), '--no-progress', '-o', str(run)])
    if code != 0:
        raise SystemExit(f'training {name} failed ({code})')
    if edgefbg(['export', str(run), '-o', str(onnx_path)]) != 0:
        raise SystemExit(f'exporting {name} failed')
    return onnx_path


def validation_set(args) -> Path:
    """The validation recordings every arm selects its epoch on, saved under ``--out``."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return save_dataset(out / 'val.npz', simulate_dataset(
        args.preset, sessions=1, seconds=0.55, seed=8, setups=4 if args.quick else 24))


def frame_cost_ms(path: Path, frames: int = 400) -> float:
    """Median ms of one batch-1 call, one thread, as ``infer`` calls it (a state model through
    its stream stepper, 10 ms between frames)."""
    model = ShapeModel(path, intra_op_threads=1)
    run = StreamStepper(model) if model.is_stateful else (lambda x, _: model.predict_packed(x))
    x = np.full((1, 3, 125), 1000.0, np.float32)
    times = []
    for k in range(frames):
        t0 = time.perf_counter()
        run(x, np.array([k * 10_000_000], np.int64))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times[20:]))


def column_errors(files: dict[str, Path], preset: str, quick: bool,
                  smooth: tuple[str, str, float] | None = None
                  ) -> dict[str, dict[str, np.ndarray]]:
    """``{column: {name: tip errors [mm]}}`` of each file on the test recordings, run as
    ``infer`` runs it; ``smooth`` = (file name, row name, tau ms): that file's predictions
    through the node's low-pass as one more row."""
    errors: dict[str, dict[str, np.ndarray]] = {}
    for col, d in test_sets(preset, quick).items():
        ds = as_dataset(d, 'bench_temporal')
        errors[col] = {}
        for name, path in files.items():
            pred = predict(ShapeModel(path), ds.spectra, recordings=ds.recording_keys(),
                           stamps=ds.stamp_ns)
            errors[col][name] = tip_errors(pred, d['truth_points'])
            if smooth is not None and name == smooth[0]:
                low = smoothed(ds, pred, SmoothingConfig(tau_ms=smooth[2]))
                errors[col][smooth[1]] = tip_errors(low, d['truth_points'])
    return errors


def cells(errors: dict[str, dict[str, np.ndarray]], name: str) -> list[str]:
    """The table cells of row ``name``: tip median (mean) per column of `COLUMNS`."""
    return [f'{np.median(errors[c][name]):.1f} ({np.mean(errors[c][name]):.1f})'
            for c in COLUMNS]


def run_summary(out: Path, run: str) -> tuple[str, dict]:
    """``'W s, E epochs, best epoch B'`` of the training run ``out/run``, and its result.json."""
    info = json.loads((out / run / 'result.json').read_text())
    history = (out / run / 'history.csv').read_text().splitlines()
    return (f'{info.get("wall_s", float("nan")):.0f} s, {len(history) - 1} epochs, '
            f'best epoch {info.get("best_epoch")}', info)


def print_tukeys(errors: dict[str, dict[str, np.ndarray]], leave_out: str) -> None:
    """Tukey's HSD per column between every row but ``leave_out`` (the file they continue)."""
    for col in COLUMNS:
        print_tukey({k: v for k, v in errors[col].items() if k != leave_out}, label=col)


def with_frames(frames: int):
    """A `train_arm` edit: the network with a causal filter over ``frames`` frames."""
    def edit(config):
        config.temporal = dataclasses.replace(config.temporal, frames=frames)
    return edit


def main() -> int:
    args = parser().parse_args()
    t0 = time.time()
    val = validation_set(args)
    files = {'shipped (3 spectra)': Path(args.base)}
    files['3 spectra, continued'] = train_arm(args, 'plain', val)
    files[f'{args.frames} frames, continued'] = train_arm(args, 'temporal', val,
                                                          with_frames(args.frames))
    smooth_name = f'3 spectra, continued, smoothing_ms {args.smooth_ms:g}'
    errors = column_errors(files, args.preset, args.quick,
                           ('3 spectra, continued', smooth_name, args.smooth_ms))
    costs = {name: frame_cost_ms(path) for name, path in files.items()
             if name != 'shipped (3 spectra)'}

    print(f'*{br.stamp()}; `bench_temporal.py --preset {args.preset} --epochs {args.epochs} '
          f'--minutes {args.minutes:g} --lr {args.lr:g} '
          f'--frames {args.frames}{" --quick" if args.quick else ""}`, '
          f'{time.time() - t0:.0f} s.*\n')
    rows = list(next(iter(errors.values())))
    print('| model | ' + ' | '.join(COLUMNS) + ' | ms per frame (batch 1, 1 thread) |')
    print('|---|' + '---:|' * (len(COLUMNS) + 1))
    for name in rows:
        row = cells(errors, name)
        cost = costs.get(name.replace(f', smoothing_ms {args.smooth_ms:g}', ''))
        row.append(f'{cost:.2f}' if cost is not None and 'smoothing' not in name else '')
        print(f'| {name} | ' + ' | '.join(row) + ' |')
    print()
    for name in ('plain', 'temporal'):
        print(f'- training {name}: {run_summary(Path(args.out), name)[0]}')
    print_tukeys(errors, 'shipped (3 spectra)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
