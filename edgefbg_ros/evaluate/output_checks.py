"""What the inference node's checks make of a model's predictions (docs/design.md §4).

``edgefbg evaluate`` and ``edgefbg calibrate`` report, next to the errors, the two checks that
``infer`` applies to every frame, with the same functions and the model file's own limits:
how many predictions are shapes the fiber cannot take, per reason
(:class:`~edgefbg_ros.runtime.plausibility.ShapeLimits`: ``infer`` would not publish them), and
how unlike the model's training data the spectra are
(:class:`~edgefbg_ros.runtime.input_score.InputScore`: its median, 99th percentile and the
fraction of samples above the model's threshold, where the file carries a score).
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.plausibility import ShapeLimits, reason_counts


def output_checks(pred: np.ndarray, spectra: np.ndarray | None,
                  metadata: dict[str, str] | None) -> dict:
    """``{'implausible': ..., 'input_score': ...}`` of predictions ``pred`` ``[N, 21, 3]``.

    ``spectra``: the inputs ``[N, 3, 125]`` (None: no input score, e.g. recorded shapes);
    ``metadata``: the model file's (without the key prefix; None or {}: a baseline or a run,
    checked against the default limits and without an input score).
    """
    metadata = metadata or {}
    limits = ShapeLimits.from_metadata(metadata)
    codes = limits.check(pred)
    n = len(codes)
    implausible = {'n': int((codes > 0).sum()),
                   'fraction': float((codes > 0).mean()) if n else 0.0,
                   'by_reason': reason_counts(codes), 'limits': limits.source}
    score = InputScore.from_metadata(metadata)
    return {'implausible': implausible,
            'input_score': (score.summary(spectra) if score is not None and spectra is not None
                            and len(spectra) else None)}


def checks_line(checks: dict) -> str:
    """One line of the checks for a verb's output (and report.md)."""
    imp = checks['implausible']
    why = ', '.join(f'{k} {v}' for k, v in imp['by_reason'].items() if v)
    text = (f"{imp['n']} of the predictions are shapes the fiber cannot take "
            f"({why or 'none'}; limits: {imp['limits']})")
    s = checks['input_score']
    if s is None:
        return text + '; no input score in the model file'
    return (text + f"; input score median {s['median']:.4g}, {100 * s['above_threshold']:.1f} % "
            f"of samples above the model's threshold {s['threshold']:.4g}")
