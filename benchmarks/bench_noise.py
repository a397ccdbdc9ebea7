"""Tip error against the spectrometer's noise level: what a noisier (or quieter) read-out costs.

A user's spectrometer runs at their integration time and source power, so its spectra carry
more or less noise than the twin's recordings the shipped model trained on. This scores
models on never-seen recordings of the ``paper`` twin whose read-out noise (shot and read
noise, ADC rounding, the dark reference's error: ``Spectrometer.read_out``) is scaled by ``k``
about the noise-free counts, ``spectra_k = expected + k (read_out - expected)``; ``k = 1`` is
the twin's own noise, ``0`` none. **Benchmark only: it uses the twin's noise-free spectra and
true shapes**, which nothing downstream of the simulator may (docs/design.md §5).

Recordings: ``bench_spectral_limit``'s sessions column (24 setups x 2 recordings of 0.55 s,
seed 7: never seen by the shipped lineage, which trained on other seeds); the tip error
against the noise-free markers. For an efficient estimator the error would grow about
linearly in ``k`` (the Fisher information scales as ``1 / k²``; ``bench_spectral_limit.py``
measures the bound at ``k = 1``); a model that gets worse with *less* noise has learned the noise's
statistics as a feature. Prints markdown::

    .venv/bin/python benchmarks/bench_noise.py --models default=models/edgefbg_siamese.onnx \\
        [--scales 0 0.5 1 1.5 2] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from bench_tables import named_models, print_tukey

from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.shapes import markers_from_kappa
from edgefbg_ros.sim.twin import SessionStream, Twin

RATE_HZ = 100.0
SPECTRA_PER_SAMPLE = 3


def recordings(preset: str, setups: int, sessions: int, seconds: float, seed: int,
               **overrides):
    """``(expected, read_out, truth markers)`` of each recording: noise-free counts ``[T, 125]``,
    the read-out ``[T, 125]`` and the noise-free markers of each sample's newest frame;
    ``overrides``: ``section__field`` twin settings on top of the preset."""
    cfg = get_preset(preset, **overrides)
    twin = Twin(cfg)
    n = int(round(seconds * RATE_HZ)) + SPECTRA_PER_SAMPLE - 1
    for setup in range(setups):
        for k in range(sessions):
            stream = SessionStream(twin, twin.setup_id(setup), seed, k, RATE_HZ)
            state = stream.advance(n)
            expected = twin.expected_spectra(state.kappa, stream.session, state.drift,
                                             state.wl_jitter)
            read = twin.spectrometer.read_out(expected, stream.rng_noise, stream.dark_ref,
                                                stream.session.noise_scale)
            truth = markers_from_kappa(state.kappa, cfg.fiber, cfg.mocap)[0]
            yield expected, read, truth[SPECTRA_PER_SAMPLE - 1:]


def samples(spectra: np.ndarray) -> np.ndarray:
    """``[T - 2, 3, 125]`` samples of three consecutive spectra (the newest last)."""
    t = len(spectra) - SPECTRA_PER_SAMPLE + 1
    return np.stack([spectra[i:i + SPECTRA_PER_SAMPLE] for i in range(t)]).astype(np.float32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--models', nargs='+', required=True, metavar='NAME=MODEL.onnx')
    ap.add_argument('--scales', nargs='+', type=float, default=[0.0, 0.5, 1.0, 1.5, 2.0])
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--setups', type=int, default=24)
    ap.add_argument('--sessions', type=int, default=2)
    ap.add_argument('--seconds', type=float, default=0.55)
    ap.add_argument('--seed', type=int, default=7)
    ap.add_argument('--threads', type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    models = {name: ShapeModel(path, intra_op_threads=args.threads)
              for name, path in named_models(args.models).items()}
    errs: dict[tuple[str, float], list[np.ndarray]] = {
        (name, k): [] for name in models for k in args.scales}
    for expected, read, truth in recordings(args.preset, args.setups, args.sessions,
                                            args.seconds, args.seed):
        for k in args.scales:
            x = samples(expected + k * (read - expected))
            for name, model in models.items():
                tip = model.predict(x)[:, -1] - truth[:, -1]
                errs[name, k].append(1e3 * np.linalg.norm(tip, axis=-1))
    n = sum(len(e) for e in errs[next(iter(errs))])
    print(f'\n{args.preset} twin, {args.setups} setups x {args.sessions} recordings x '
          f'{args.seconds:g} s (seed {args.seed}, n = {n}); read-out noise scaled by k. '
          'Tip median [mm] (mean):\n')
    print('| model | ' + ' | '.join(f'k = {k:g}' for k in args.scales) + ' |')
    print('|---|' + '---:|' * len(args.scales))
    for name in models:
        cells = [np.concatenate(errs[name, k]) for k in args.scales]
        print(f'| {name} | ' + ' | '.join(f'{np.median(c):.1f} ({np.mean(c):.1f})'
                                          for c in cells) + ' |')
    if len(models) > 1:
        print('\nTukey HSD on the tip error (A - B, mean mm [95 % CI], p):')
        for k in args.scales:
            print_tukey({name: np.concatenate(errs[name, k]) for name in models}, f'k = {k:g}')
    print(f'\nwall {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
