"""Offline evaluation: docs/design.md §8 metrics, per-model reports and method comparisons.

- :mod:`.metrics` — tip error / RMSE per sample and the metrics.json summary;
- :mod:`.report` — one model's report directory (metrics.json, report.md, Figs. 7 and 8);
- :mod:`.compare` — several methods: Fig. A3 box plot, Tukey HSD, Tables 1/2;
- :mod:`.predictors` — load an ONNX model, a baseline JSON or a training run.
"""

from edgefbg_ros.evaluate.metrics import per_sample_errors, shape_metrics

__all__ = ['per_sample_errors', 'shape_metrics']
