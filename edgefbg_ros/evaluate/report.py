"""One model's evaluation report: metrics.json (docs/design.md §8), report.md and figures.

Written by ``edgefbg evaluate``. Files in ``out_dir``:

- ``metrics.json`` — exactly the docs/design.md §8 schema (:func:`..metrics.shape_metrics`);
- ``report.md`` — the numbers in the layout of the paper's Tables 1/2 plus the full statistics;
- ``marker_errors.png`` — per-marker Euclidean distance box plot, first marker excluded (Fig. 8);
- ``typical_shape.png`` — predicted vs true shape of the sample with the median tip error, with
  XY/XZ/YZ projections (Fig. 7);
- ``errors.npz`` — per-sample ``tip_mm``, ``rmse_mm`` and ``marker_mm`` so that several reports
  can be compared later (:func:`..compare.compare_methods`) without re-running the models;
- ``checks.json`` — where given, what ``infer``'s checks make of the predictions
  (:func:`..output_checks.output_checks`: implausible shapes per reason, the input score).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from edgefbg_ros.checks.dataset import read_npz
from edgefbg_ros.errors import FileContentError
from edgefbg_ros.evaluate import plots
from edgefbg_ros.evaluate.metrics import (
    STAT_KEYS,
    marker_errors,
    per_sample_errors,
    shape_metrics,
)
from edgefbg_ros.evaluate.output_checks import checks_line

METRICS_FILE = 'metrics.json'
REPORT_FILE = 'report.md'
MARKER_FIGURE = 'marker_errors.png'
SHAPE_FIGURE = 'typical_shape.png'
ERRORS_FILE = 'errors.npz'
CHECKS_FILE = 'checks.json'


def typical_index(tip_mm: np.ndarray) -> int:
    """Index of the sample whose tip error is the median one (the paper's "typical case").

    For an even count the lower of the two middle samples is taken, so the index is a real
    sample. Falls back to sample 0 when no tip error is defined.
    """
    tip = np.asarray(tip_mm, dtype=np.float64)
    idx = np.flatnonzero(np.isfinite(tip))
    if idx.size == 0:
        return 0
    order = idx[np.argsort(tip[idx], kind='stable')]
    return int(order[(order.size - 1) // 2])


def _fmt(x: float | None) -> str:
    return '—' if x is None else f'{x:.2f}'


def table_row(name: str, metrics: dict, *, bold: bool = False) -> str:
    """One markdown row in the paper's Table 1/2 layout: tip median, IQR, RMSE median, IQR."""
    cells = [_fmt(metrics['tip_mm']['median']), _fmt(metrics['tip_mm']['iqr']),
             _fmt(metrics['rmse_mm']['median']), _fmt(metrics['rmse_mm']['iqr'])]
    if bold:
        cells = [f'**{c}**' for c in cells]
        name = f'**{name}**'
    return f'| {name} | ' + ' | '.join(cells) + ' |'


TABLE_HEADER = ('| method | tip error median [mm] | tip error IQR [mm] | RMSE median [mm] '
                '| RMSE IQR [mm] |\n|---|---:|---:|---:|---:|')
"""Header of the paper's Tables 1 and 2 (the two-level header flattened for markdown)."""


def _markdown(name: str, metrics: dict, info: dict, typical: int, tip: np.ndarray) -> str:
    lines = [f'# Evaluation: {name}', '']
    for key, value in info.items():
        lines.append(f'- {key}: {value}')
    n_tip = int(np.isfinite(tip).sum())
    lines += [f'- samples: {metrics["n"]} ({n_tip} with the tip marker tracked)', '',
              '## Shape evaluation errors (layout of the paper\'s Tables 1 and 2)', '',
              TABLE_HEADER, table_row(name, metrics), '',
              '## Statistics', '', '| metric | ' + ' | '.join(STAT_KEYS) + ' |',
              '|---|' + '---:|' * len(STAT_KEYS)]
    for key in ('tip_mm', 'rmse_mm'):
        lines.append(f'| {key} | ' + ' | '.join(_fmt(metrics[key][k]) for k in STAT_KEYS) + ' |')
    per = metrics['per_marker_median_mm']
    lines += ['', 'Tip = last marker; RMSE over markers 2–21 (the clamped base is left out); '
              'markers lost by the mocap are left out of both (docs/design.md §8).', '',
              '## Per-marker median Euclidean distance [mm]', '',
              '| marker | ' + ' | '.join(str(i + 1) for i in range(len(per))) + ' |',
              '|---|' + '---:|' * len(per),
              '| median | ' + ' | '.join(_fmt(v) for v in per) + ' |', '',
              f'![per-marker errors]({MARKER_FIGURE})', '',
              f'## Typical shape (sample {typical}, median tip error '
              f'{_fmt(float(tip[typical]) if np.isfinite(tip[typical]) else None)} mm)', '',
              f'![typical shape]({SHAPE_FIGURE})', '']
    return '\n'.join(lines)


def write_report(out_dir: str | Path, name: str, pred: np.ndarray, truth: np.ndarray, *,
                 info: dict | None = None, checks: dict | None = None) -> dict:
    """Write metrics.json, report.md, the two figures and errors.npz; return the metrics.

    ``pred`` and ``truth`` are ``[N, 21, 3]`` in m (truth may hold NaN for lost markers);
    ``info`` adds free-form lines (model, data, split) to report.md; ``checks``
    (:func:`..output_checks.output_checks`) goes to checks.json and a line of report.md.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = shape_metrics(pred, truth)
    d = marker_errors(pred, truth)
    tip, rmse = per_sample_errors(pred, truth)
    (out / METRICS_FILE).write_text(json.dumps(metrics, indent=2) + '\n')
    np.savez(out / ERRORS_FILE, tip_mm=tip, rmse_mm=rmse, marker_mm=d)
    labels = [str(i) for i in range(2, d.shape[1] + 1)]
    plots.boxplot(out / MARKER_FIGURE, list(d[:, 1:].T), labels, xlabel='marker',
                  ylabel='Euclidean distance [mm]',
                  title=f'{name}: per-marker error (first marker excluded)')
    k = typical_index(tip)
    plots.shape_figure(out / SHAPE_FIGURE, np.asarray(pred)[k], np.asarray(truth)[k],
                       title=f'{name}: typical shape (sample {k}, median tip error)')
    info = dict(info or {})
    if checks is not None:
        (out / CHECKS_FILE).write_text(json.dumps(checks, indent=2) + '\n')
        info['checks'] = checks_line(checks)
    (out / REPORT_FILE).write_text(_markdown(name, metrics, info, k, tip))
    return metrics


def load_errors(report_dir: str | Path) -> dict[str, np.ndarray]:
    """Read back a report's ``errors.npz`` (``tip_mm``, ``rmse_mm``, ``marker_mm``)."""
    path = Path(report_dir) / ERRORS_FILE
    if not path.is_file():
        raise FileNotFoundError(f'{path}: not an evaluation report directory (no {ERRORS_FILE})')
    errors = read_npz(path, what='evaluation report')
    missing = [k for k in ('tip_mm', 'rmse_mm') if k not in errors]
    if missing:
        raise FileContentError(f'{path}: not an evaluation report (no {", ".join(missing)})')
    return errors
