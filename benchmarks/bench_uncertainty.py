"""How a model's sigma per shape (``edgefbg uncertainty``) holds on recordings never used.

The sigma of ``--model`` is fitted (`learn.uncertainty.fit_uncertainty`) on twin recordings the
model never saw: new sessions of its known setups 0-23 (seed 1001) and new setups 36-47 (seed
5151); then judged on the recordings the headline table uses for those columns (known setups
0-23, seed 7; new setups 24-35, seed 4242), which neither the model nor the sigma saw. Per
variant and test set: the fraction of tips within 2.5 sigma (nominal 90 %), the rank
correlation of the tip's sigma with its error (issue target: >= 0.5), the medians of the tip's
sigma and error, and per recording (the fraction holds over all samples, not in each
recording): the 10th percentile of the recordings' fractions within 2.5 sigma and how many
recordings have under 75 % of their tips within it. A ``--model`` with a sigma of its own gets
the row ``the file's own sigma`` first (its factors from its metadata). ``steps 0`` is the
reference without features: one sigma per marker, scaled out of fold alone (its rank
correlation is undefined). The variants are what the map reads (`UncertaintyConfig.inputs`):
the network's features (``--components`` of them), the predicted tip's bend, and both. The
reference row ranks the errors by the true tip's bend (it reads the twin's truth): how much of
the error the shape's bend alone can rank. The row ``the tip's spread under read-out noise``
ranks them by how far the predicted tip moves when each bin gets the noise the recordings
themselves show (`runtime.noise.bin_noise_variance`, ``--noise-draws`` draws): a Monte-Carlo
sigma of the input noise, which can rank only the part of the error that noise makes (its
rank correlation alone; it is not fitted). ``a factor per group`` takes the fit recordings as
two groups (known setups, new setups; what ``edgefbg uncertainty`` does with one ``--data`` per
group) and writes the larger of the two groups' factors (both printed).

    .venv/bin/python benchmarks/bench_uncertainty.py [--model models/edgefbg_siamese.onnx]
        [--components 4,8,16] [--fit-seconds 3] [--noise-draws 4] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time
from pathlib import Path

import numpy as np
import onnx
from scipy import stats

from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.data.dataset.arrays import concat_datasets, dataset_from_arrays
from edgefbg_ros.evaluate.output_checks import uncertainty_summary
from edgefbg_ros.learn.uncertainty import (
    UncertaintyConfig,
    bend_input,
    features_and_points,
    fit_uncertainty,
)
from edgefbg_ros.runtime.noise import bin_noise_variance
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

REPO = Path(__file__).resolve().parents[1]
TESTS = ('sessions of known setups', 'new setups')


def _sets(preset: str, fit_s: float) -> dict:
    def sim(**kw):
        return dataset_from_arrays(simulate_dataset(preset, **kw), source='bench_uncertainty')
    return {
        'fit: known setups': sim(sessions=1, seconds=fit_s, seed=1001, setups=24),
        'fit: new setups': sim(sessions=2, seconds=fit_s, seed=5151, setups=12, first_setup=36),
        'sessions of known setups': sim(sessions=2, seconds=0.55, seed=7, setups=24),
        'new setups': sim(sessions=4, seconds=1.5, seed=4242, setups=12, first_setup=24),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--model', default=str(REPO / SHIPPED_MODEL))
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--components', default='4,8,16')
    ap.add_argument('--fit-seconds', type=float, default=3.0)
    ap.add_argument('--noise-draws', type=int, default=4)
    ap.add_argument('--threads', type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    proto = onnx.load(args.model)
    sets = _sets(args.preset, args.fit_seconds)
    outs = {name: features_and_points(proto, ds.spectra, args.threads,  # a state model: along
                                      recording=ds.recording_keys(),   # its recordings
                                      stamp_ns=ds.stamp_ns)
            for name, ds in sets.items()}
    fit = concat_datasets([sets['fit: known setups'], sets['fit: new setups']])
    fit_out = tuple(np.concatenate([outs['fit: known setups'][i], outs['fit: new setups'][i]])
                    for i in range(2))
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True,
                            text=True, cwd=REPO).stdout.strip()
    print(f'\n*{time.strftime("%Y-%m-%d")}, `{commit}`, {platform.processor() or "cpu"}, '
          f'{args.threads} threads; model {Path(args.model).name}, preset {args.preset}; '
          f'fitted on {len(fit)} samples of {len(np.unique(fit.setup))} setups*\n')
    print('| sigma | out-of-fold factor | test | tips within 2.5 sigma | rank correlation | '
          'tip sigma median [mm] | tip error median [mm] | per recording: p10 within, '
          'recordings below 75 % |')
    print('|---|---:|---|---:|---:|---:|---:|---:|')

    def row(label: str, factor: str, name: str, sigma: np.ndarray) -> None:
        ds = sets[name]
        u = uncertainty_summary(outs[name][1], sigma, ds.points, ds.recording_keys())
        rho = '–' if u['spearman'] is None else f"{u['spearman']:.2f}"
        print(f"| {label} | {factor} | {name} | {100 * u['within_90']:.1f} % | "
              f"{rho} | {u['tip_sigma_median_mm']:.1f} | {u['tip_error_median_mm']:.1f} | "
              f"{100 * u['within_90_recording_p10']:.0f} %, {u['recordings_below_75']} of "
              f"{u['recordings']} |")

    shipped = ShapeModel(args.model, intra_op_threads=args.threads)
    if shipped.has_sigma:
        meta = json.loads(shipped.metadata['uncertainty'])
        factor = '/'.join(f'{f:.2f}' for f in meta.get('group_factors', [meta['factor']]))
        for name in TESTS:
            ds = sets[name]
            packed = shipped.predict_recordings(ds.spectra, ds.recording_keys(), ds.stamp_ns)
            row("the file's own sigma", factor, name, packed[..., 3:])
    variants = [('per marker (steps 0)', UncertaintyConfig(steps=0))]
    variants += [(f'features, {k} components', UncertaintyConfig(inputs='features',
                                                                components=int(k)))
                 for k in args.components.split(',')]
    variants += [('bend', UncertaintyConfig(inputs='bend')),
                 ('bend + features, 4 components', UncertaintyConfig(inputs='bend+features'))]
    groups = np.repeat([0, 1], [len(sets['fit: known setups']), len(sets['fit: new setups'])])
    for label, cfg in variants + [('bend, a factor per group', UncertaintyConfig(inputs='bend'))]:
        res = fit_uncertainty(proto, fit, cfg, outputs=fit_out,
                              groups=groups if 'per group' in label else None)
        factor = '/'.join(f'{f:.2f}' for f in res.group_factors)
        for name in TESTS:
            row(label, factor, name, res.sigma(*outs[name])[..., None])

    def rank_row(label: str, name: str, ranker: np.ndarray) -> None:
        """A row of the rank correlation alone: ``ranker`` [N] against the tip error."""
        truth = sets[name].points[:, -1]
        err = np.linalg.norm(outs[name][1][:, -1] - truth, axis=-1)
        ok = np.isfinite(err) & np.isfinite(ranker)
        rho = stats.spearmanr(ranker[ok], err[ok]).statistic
        print(f'| {label} | – | {name} | – | {rho:.2f} | – | {np.median(err[ok]) * 1e3:.1f} | |')

    rng = np.random.default_rng(0)
    for name in TESTS:
        ds = sets[name]
        std = np.sqrt(bin_noise_variance(ds.spectra)).astype(np.float32)
        tip, keys = outs[name][1][:, -1], ds.recording_keys()
        spread = np.mean([np.linalg.norm(shipped.predict_recordings(
            ds.spectra + rng.standard_normal(ds.spectra.shape).astype(np.float32) * std,
            keys, ds.stamp_ns)[:, -1, :3] - tip, axis=-1)
            for _ in range(args.noise_draws)], axis=0)
        rank_row(f"the tip's spread under read-out noise ({args.noise_draws} draws)", name, spread)
    for name in TESTS:
        truth = sets[name].points
        bend = np.full(len(truth), np.nan)
        whole = np.isfinite(truth[:, -1]).all(axis=-1)
        bend[whole] = bend_input(truth[whole])[:, 0]
        rank_row("reference: the true tip's bend (reads the truth)", name, bend)
    print(f'\nwall {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
