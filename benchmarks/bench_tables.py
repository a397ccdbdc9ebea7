"""Shared pieces of the accuracy benchmarks that compare methods on simulated recordings."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

from edgefbg_ros.data.dataset.load import Dataset
from edgefbg_ros.evaluate.method_comparison import tukey_table
from edgefbg_ros.evaluate.metrics import per_sample_errors


def as_dataset(d: dict, source: str) -> Dataset:
    """A simulated dict as a Dataset (spectra, markers, ids only; no ``truth_`` key)."""
    return Dataset(spectra=d['spectra'], wavelengths=d['wavelengths'], points=d['points'],
                   stamp_ns=d['stamp_ns'], session=d['session'], setup=d['setup'],
                   meta={'source': source})


def tip_errors(pred: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Per-sample tip error (mm)."""
    return per_sample_errors(pred, points)[0]


def named_models(specs: Sequence[str]) -> dict[str, str]:
    """``NAME=MODEL.onnx`` (or a bare path, named by its stem) -> ``{name: path}``."""
    pairs = [s.split('=', 1) if '=' in s else (Path(s).stem, s) for s in specs]
    names = [n for n, _ in pairs]
    if len(set(names)) < len(names):
        raise SystemExit(f'two models named alike ({names}): give them as NAME=MODEL.onnx')
    return dict(pairs)


def print_error_table(errors: Mapping[str, Mapping[float, Sequence[np.ndarray]]],
                      columns: Sequence[float], unit: str) -> None:
    """Markdown: one row per method, one column per length; cells "median (mean)" in mm of
    the per-sample errors pooled over the arrays given, "–" where there are none."""
    print('| method | ' + ' | '.join(f'{c:g} {unit}' for c in columns) + ' |')
    print('|---|' + '---:|' * len(columns))
    for name, per in errors.items():
        cells = []
        for c in columns:
            if not len(per.get(c, ())):
                cells.append('–')
                continue
            e = np.concatenate(list(per[c]))
            cells.append(f'{np.nanmedian(e):.1f} ({np.nanmean(e):.1f})')
        print(f'| {name} | ' + ' | '.join(cells) + ' |')


def print_tukey(groups: Mapping[str, np.ndarray], label: str = '',
                keep: Sequence[str] | None = None) -> None:
    """Markdown bullets of Tukey's HSD on per-sample errors (mm): ``- label: A - B: diff [95 %
    CI], p``; only pairs with a member of ``keep`` when given. Consecutive samples are
    correlated, so the p-values are optimistic."""
    lead = f'{label}: ' if label else ''
    for t in tukey_table(groups):
        if keep is None or t['a'] in keep or t['b'] in keep:
            print(f"- {lead}{t['a']} - {t['b']}: {t['mean_diff_mm']:+.1f} "
                  f"[{t['ci_low_mm']:+.1f}, {t['ci_high_mm']:+.1f}], p = {t['pvalue']:.2g}")


def print_by_setup(setups: Sequence[int], errors: Mapping[str, Sequence[np.ndarray]],
                   what: str) -> None:
    """Markdown: tip median (mean) of each setup per method, then per pair of methods the
    setups where the second wins and a Wilcoxon signed-rank test over the setups' means.

    ``errors[method][i]`` holds the per-sample errors of ``setups[i]``. Setups differ far more
    than samples of one setup (one model's tip median varied several-fold over twelve setups,
    833efa0), so a
    sample-level Tukey HSD over a few setups is very optimistic; the test over setups is the
    honest one (it needs six setups or more).
    """
    rows = list(errors)
    print(f'\n{what}, tip median (mean) per setup [mm]:\n')
    print('| setup | ' + ' | '.join(rows) + ' |')
    print('|---|' + '---:|' * len(rows))
    for i, s in enumerate(setups):
        print(f'| {s} | ' + ' | '.join(f'{np.nanmedian(errors[r][i]):.1f} '
                                      f'({np.nanmean(errors[r][i]):.1f})' for r in rows) + ' |')
    if len(setups) < 6:
        return
    means = {r: np.array([np.nanmean(e) for e in errors[r]]) for r in rows}
    print('\nPer-setup mean tip error, A - B (Wilcoxon signed-rank over the setups):')
    for i, a in enumerate(rows):
        for b in rows[i + 1:]:
            diff = means[a] - means[b]
            print(f'- {a} - {b}: median {np.median(diff):+.1f} mm, B better on '
                  f'{int((diff > 0).sum())} of {len(diff)} setups, '
                  f'p = {wilcoxon(diff).pvalue:.2g}')


MIN_BIN_SAMPLES = 20
"""A bin with fewer samples shows "–" in `binned_medians`."""


def bin_labels(edges: Sequence[float], sep: str = '-') -> list[str]:
    """``lo<sep>hi`` labels of the bins between consecutive ``edges``."""
    return [f'{lo:g}{sep}{hi:g}' for lo, hi in zip(edges[:-1], edges[1:])]


def binned_medians(errors: np.ndarray, idx: np.ndarray, bins: int) -> list[str]:
    """Median of ``errors`` in each bin ``0..bins-1`` of ``idx`` (mm, one decimal), "–" where
    a bin holds fewer than `MIN_BIN_SAMPLES`."""
    return [f'{np.nanmedian(errors[idx == i]):.1f}'
            if np.count_nonzero(idx == i) >= MIN_BIN_SAMPLES else '–' for i in range(bins)]
