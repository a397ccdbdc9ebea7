"""What the inference node's checks make of a model's predictions (docs/design.md §4).

``edgefbg evaluate`` and ``edgefbg calibrate`` report, next to the errors, the two checks that
``infer`` applies to every frame, with the same functions and the model file's own limits:
how many predictions are shapes the fiber cannot take, per reason
(:class:`~edgefbg_ros.runtime.plausibility.ShapeLimits`: ``infer`` would not publish them), and
how unlike the model's training data the spectra are
(:class:`~edgefbg_ros.runtime.input_score.InputScore`: its median, 99th percentile and the
fraction of samples above the model's threshold, where the file carries a score). For a
model with ``points_sigma`` (§4) ``edgefbg evaluate`` adds how its sigma holds on the data
(`uncertainty_summary`: the fraction of tips within ``SIGMA_90`` sigma, which a calibrated
sigma keeps near 90 %, and the rank correlation of the tip's sigma with its error).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from edgefbg_ros.contract import SIGMA_90
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.plausibility import ShapeLimits, reason_counts


def uncertainty_summary(pred: np.ndarray, sigma: np.ndarray, truth: np.ndarray,
                        recording: np.ndarray | None = None) -> dict:
    """How a model's sigma ``[N, 21, c]`` (m) holds for predictions ``pred`` against ``truth``.

    ``within_90``: the fraction of the tips (where the truth has one) whose error is below
    ``SIGMA_90`` times the tip's sigma (per coordinate: their RMS); ``spearman``: the rank
    correlation of the tip's sigma and error; medians in mm. With ``recording`` (``[N]`` or
    ``[N, k]`` keys, docs/design.md §5), also the spread of ``within_90`` over recordings
    (`recording_coverage`): the fraction holds over all samples, not in each recording.
    """
    tip_sigma = np.sqrt(np.mean(np.asarray(sigma)[:, -1, :] ** 2, axis=-1))
    err = np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1)
    ok = np.isfinite(err) & np.isfinite(tip_sigma)
    n = int(ok.sum())
    if n < 2:
        return {'n': n, 'within_90': None, 'spearman': None, 'tip_sigma_median_mm': None,
                'tip_error_median_mm': None}
    out = {'n': n, 'within_90': float(np.mean(err[ok] <= SIGMA_90 * tip_sigma[ok])),
           'spearman': (float(stats.spearmanr(tip_sigma[ok], err[ok]).statistic)
                        if np.ptp(tip_sigma[ok]) > 0 else None),
           'tip_sigma_median_mm': float(np.median(tip_sigma[ok]) * 1e3),
           'tip_error_median_mm': float(np.median(err[ok]) * 1e3)}
    if recording is not None:
        out |= recording_coverage(err[ok] <= SIGMA_90 * tip_sigma[ok], np.asarray(recording)[ok])
    return out


def recording_coverage(within: np.ndarray, recording: np.ndarray) -> dict:
    """The spread over recordings of the fraction ``within`` (``[N]`` bools).

    ``recording``: ``[N]`` or ``[N, k]`` keys. ``recordings``, ``within_90_recording_min``,
    ``_p10`` and ``_median``, and ``recordings_below_75`` (recordings with under 75 % of their
    tips within the radius: a shape consistently wrong by more than its sigma says).
    """
    keys = recording.reshape(len(recording), -1)
    rec = np.unique(keys, axis=0, return_inverse=True)[1].ravel()
    frac = np.bincount(rec, weights=within.astype(float)) / np.bincount(rec)
    return {'recordings': int(len(frac)),
            'within_90_recording_min': float(frac.min()),
            'within_90_recording_p10': float(np.quantile(frac, 0.1)),
            'within_90_recording_median': float(np.median(frac)),
            'recordings_below_75': int((frac < 0.75).sum())}


def output_checks(pred: np.ndarray, spectra: np.ndarray | None,
                  metadata: dict[str, str] | None, *, sigma: np.ndarray | None = None,
                  truth: np.ndarray | None = None, recording: np.ndarray | None = None
                  ) -> dict:
    """``{'implausible': ..., 'input_score': ...}`` of predictions ``pred`` ``[N, 21, 3]``.

    ``spectra``: the inputs ``[N, 3, 125]`` (None: no input score, e.g. recorded shapes);
    ``metadata``: the model file's (without the key prefix; None or {}: a baseline or a run,
    checked against the default limits and without an input score). With the model's
    ``sigma`` and the ``truth``, also ``'uncertainty'`` (`uncertainty_summary`, per recording
    where ``recording`` gives each sample's).
    """
    metadata = metadata or {}
    limits = ShapeLimits.from_metadata(metadata)
    codes = limits.check(pred)
    n = len(codes)
    implausible = {'n': int((codes > 0).sum()),
                   'fraction': float((codes > 0).mean()) if n else 0.0,
                   'by_reason': reason_counts(codes), 'limits': limits.source}
    score = InputScore.from_metadata(metadata)
    out = {'implausible': implausible,
           'input_score': (score.summary(spectra) if score is not None and spectra is not None
                           and len(spectra) else None)}
    if sigma is not None and truth is not None:
        out['uncertainty'] = uncertainty_summary(pred, sigma, truth, recording)
    return out


def checks_line(checks: dict) -> str:
    """One line of the checks for a verb's output (and report.md)."""
    imp = checks['implausible']
    why = ', '.join(f'{k} {v}' for k, v in imp['by_reason'].items() if v)
    text = (f"{imp['n']} of the predictions are shapes the fiber cannot take "
            f"({why or 'none'}; limits: {imp['limits']})")
    s = checks['input_score']
    if s is None:
        text += '; no input score in the model file'
    else:
        text += (f"; input score median {s['median']:.4g}, {100 * s['above_threshold']:.1f} % "
                 f"of samples above the model's threshold {s['threshold']:.4g}")
    u = checks.get('uncertainty')
    if u and u['within_90'] is not None:
        rho = 'none' if u['spearman'] is None else f"{u['spearman']:.2f}"
        text += (f"; tips within {SIGMA_90:.1f} sigma: {100 * u['within_90']:.1f} % (nominal 90), "
                 f"tip sigma median {u['tip_sigma_median_mm']:.1f} mm, rank correlation with the "
                 f'error {rho}')
    return text
