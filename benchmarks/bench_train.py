"""Training and inference throughput of the paper CNN (issue 3 "Speed").

Compares ``edgefbg_ros.learn.fit`` (samples/s of its epochs, as recorded in the history) with a
bare torch loop (forward + backward + optimizer step, repeated on one batch already in memory,
same model, batch size and optimizer), and reports inference samples/s of the torch model and
of the exported ONNX model (onnxruntime). Prints numbers; asserts nothing.

    .venv/bin/python benchmarks/bench_train.py [--samples 4096] [--batch 128] [--threads 2]
        [--model cnn|siamese] [--epochs 2] [--precision auto|fp32|bf16] [--partner-no-grad]
        [--temporal-frames 11]

``--precision`` applies to both loops (bf16 autocast where it resolves to bf16; ``auto`` means
bf16 only on a CPU with native bf16, see ``learn.precision``): run it with ``fp32`` and ``bf16``
to see what emulated bf16 costs on a CPU without it. ``--partner-no-grad`` (Siamese only) runs
the partner forward without backward (``SiameseConfig.partner_grad = False``).
``--temporal-frames N`` (CNN only) times the model of the recent past (``train
--temporal-frames``, docs/design.md §4): both loops step on chunks of ``temporal.chunk``
consecutive frames, ``batch / chunk`` of them, BatchNorm frozen as `tasks.SequenceTask` does;
the unit is frames.
"""

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from helpers_learn import synthetic_dataset  # noqa: E402

from edgefbg_ros.learn import export_onnx, fit, preset  # noqa: E402
from edgefbg_ros.learn.losses import regression_loss, siamese_loss  # noqa: E402
from edgefbg_ros.learn.network import ShapeRegressor, predict_points  # noqa: E402
from edgefbg_ros.learn.optim import make_optimizer  # noqa: E402
from edgefbg_ros.learn.precision import resolve_precision  # noqa: E402
from edgefbg_ros.learn.siamese import SiameseNet  # noqa: E402
from edgefbg_ros.learn.temporal import TemporalRegressor  # noqa: E402


def bare_loop(cfg, batch, steps, bf16=False):
    torch.manual_seed(0)
    x = torch.randn(batch, 3, 125)
    y = torch.randn(batch, 63)
    if cfg.model == 'siamese':
        net = SiameseNet(cfg.arch)
        x2 = torch.randn(batch, 3, 125)
        t = (torch.rand(batch) < 0.5).float()
        s = cfg.siamese

        def loss_fn():
            ya, yb, sim = net(x, x2, s.partner_grad)
            return siamese_loss(sim, t, ya, y, yb, y, alpha=s.alpha, delta=s.delta,
                                margin=s.margin)
    elif cfg.temporal.enabled:
        net = TemporalRegressor(cfg.arch, cfg.temporal.frames)
        length = cfg.temporal.chunk
        chunks = max(1, round(batch / length))
        x, y = torch.randn(chunks, length, 3, 125), torch.randn(chunks * length, 63)
        batch = chunks * length
        f = regression_loss(cfg.loss.name, cfg.loss.delta)

        def loss_fn():
            return f(net(x).flatten(0, 1), y)
    else:
        net = ShapeRegressor(cfg.arch)
        f = regression_loss(cfg.loss.name, cfg.loss.delta)

        def loss_fn():
            return f(net(x), y)
    opt = make_optimizer(cfg.optim, net.parameters())
    net.train()
    if cfg.temporal.enabled and cfg.temporal.freeze_norm:
        for mod in net.modules():
            if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                mod.eval()
    for k in range(steps + 2):
        if k == 2:
            t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with torch.autocast('cpu', dtype=torch.bfloat16, enabled=bf16):
            loss = loss_fn()
        loss.backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--samples', type=int, default=4096)
    ap.add_argument('--batch', type=int, default=128)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--epochs', type=int, default=2)
    ap.add_argument('--model', choices=('cnn', 'siamese'), default='cnn')
    ap.add_argument('--precision', choices=('auto', 'fp32', 'bf16'), default='fp32')
    ap.add_argument('--partner-no-grad', action='store_true')
    ap.add_argument('--temporal-frames', type=int, default=1,
                    help='frames of a model of the recent past (CNN only; 1: none)')
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = preset('paper' if args.model == 'cnn' else 'paper_siamese')
    cfg.batch_size, cfg.epochs, cfg.patience = args.batch, args.epochs, args.epochs
    cfg.precision = args.precision
    cfg.siamese.partner_grad = not args.partner_no_grad
    if args.temporal_frames > 1:
        if args.model != 'cnn':
            ap.error('--temporal-frames: a model of the recent past is a CNN (--model cnn)')
        cfg.temporal = dataclasses.replace(cfg.temporal, frames=args.temporal_frames)
    precision, why = resolve_precision(args.precision, 'cpu')
    ds = synthetic_dataset(args.samples + 512, 4, seed=0)
    train, val = ds.subset(np.arange(args.samples)), ds.subset(np.arange(args.samples, len(ds)))
    steps = max(4, args.samples // args.batch // 2)
    bare = bare_loop(cfg, args.batch, steps, bf16=precision == 'bf16')
    with tempfile.TemporaryDirectory() as tmp:
        res = fit(cfg, train, val, run_dir=tmp, progress=False)
        loop = max(h['samples_per_s'] for h in res.history)
        onnx_path = export_onnx(res, Path(tmp) / 'm.onnx')
        import onnxruntime as ort
        so = ort.SessionOptions()
        so.intra_op_num_threads = args.threads
        sess = ort.InferenceSession(str(onnx_path), so, providers=['CPUExecutionProvider'])
        x = val.spectra[:512]

        def feed(xs):          # a state model's states start from zeros (docs/design.md §4)
            return {i.name: xs if i.name == 'spectra' else
                    np.zeros((len(xs), *i.shape[1:]), np.float32) for i in sess.get_inputs()}
        sess.run(None, feed(x))
        t0 = time.perf_counter()
        sess.run(None, feed(x))
        ort_sps = len(x) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for k in range(64):
            sess.run(None, feed(x[k:k + 1]))
        ort_ms = (time.perf_counter() - t0) / 64 * 1e3
        predict_points(res.model, x)
        t0 = time.perf_counter()
        predict_points(res.model, x)
        torch_sps = len(x) / (time.perf_counter() - t0)
    unit = ('pairs' if args.model == 'siamese' else
            'frames' if cfg.temporal.enabled else 'samples')
    partner = ', partner forward only' if args.model == 'siamese' and args.partner_no_grad else ''
    past = f', {args.temporal_frames} frames' if cfg.temporal.enabled else ''
    print(f'model {args.model}{partner}{past}, batch {args.batch}, threads {args.threads}, '
          f'{args.samples} training samples, precision {precision} ({why})')
    print(f'bare torch loop (fwd+bwd+step, one batch): {bare:8.1f} {unit}/s')
    print(f'learn.fit epochs (best of {len(res.history)}):       {loop:8.1f} {unit}/s  '
          f'ratio {loop / bare:.2f}x')
    print(f'inference torch (batch 512):               {torch_sps:8.1f} samples/s')
    print(f'inference onnxruntime (batch 512):         {ort_sps:8.1f} samples/s; '
          f'batch 1: {ort_ms:.2f} ms/sample')


if __name__ == '__main__':
    main()
