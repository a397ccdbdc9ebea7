"""Comparison of several methods on the same test set (the paper's Tables 1, 2 and Fig. A3).

The paper compares its seven models by the tip-error box plot of Fig. A3 and by Tukey's HSD
pairwise test (appendix "Significance Test"), and tabulates median and IQR of tip error and
RMSE (Tables 1 and 2). :func:`compare_methods` writes all three for any set of methods, using
``scipy.stats.tukey_hsd`` for the test.

Files in ``out_dir``: ``tip_errors.png`` (Fig. A3), ``comparison.md`` (tables), and
``comparison.json`` (the same numbers, machine-readable).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from edgefbg_ros.evaluate import plots
from edgefbg_ros.evaluate.metrics import summarize
from edgefbg_ros.evaluate.report import TABLE_HEADER, table_row

FIGURE = 'tip_errors.png'
MARKDOWN = 'comparison.md'
JSON = 'comparison.json'
ALPHA = 0.05
"""Significance level of the Tukey HSD table (the paper calls p close to zero significant)."""


def _finite(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).ravel()
    return v[np.isfinite(v)]


def tukey_table(groups: Mapping[str, np.ndarray]) -> list[dict]:
    """Tukey's HSD between every pair of groups (``scipy.stats.tukey_hsd``).

    Returns one row per unordered pair ``(a, b)``: mean difference a − b in mm, its 95 %
    family-wise confidence interval, the adjusted p-value and whether it is below
    :data:`ALPHA`. NaNs are dropped first; fewer than two non-empty groups give no rows.
    """
    names = [k for k, v in groups.items() if _finite(v).size >= 2]
    if len(names) < 2:
        return []
    data = [_finite(groups[k]) for k in names]
    res = stats.tukey_hsd(*data)
    ci = res.confidence_interval(confidence_level=1.0 - ALPHA)
    rows = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            p = float(res.pvalue[i, j])
            rows.append({'a': names[i], 'b': names[j], 'mean_diff_mm': float(res.statistic[i, j]),
                         'ci_low_mm': float(ci.low[i, j]), 'ci_high_mm': float(ci.high[i, j]),
                         'pvalue': p, 'significant': bool(p < ALPHA)})
    return rows


def _summary(tip: np.ndarray, rmse: np.ndarray | None) -> dict:
    return {'n': int(_finite(tip).size), 'tip_mm': summarize(tip),
            'rmse_mm': summarize(rmse if rmse is not None else np.empty(0))}


def _table(caption: str, names: Sequence[str], summary: dict) -> list[str]:
    medians = {k: summary[k]['tip_mm']['median'] for k in names}
    finite = {k: v for k, v in medians.items() if v is not None}
    best = min(finite, key=finite.get) if len(finite) > 1 else None
    return [f'### {caption}', '', TABLE_HEADER,
            *(table_row(k, summary[k], bold=k == best) for k in names), '']


def _p(p: float) -> str:
    return f'{p:.2e}' if p < 1e-3 else f'{p:.3f}'


def compare_methods(errors: Mapping[str, np.ndarray], out_dir: str | Path, *,
                    rmse: Mapping[str, np.ndarray] | None = None,
                    tables: Mapping[str, Sequence[str]] | None = None,
                    title: str = 'Method comparison') -> dict:
    """Compare methods by their per-sample tip errors (mm); write figure, tables, JSON.

    ``errors`` maps a method name to its tip errors on the shared test set; ``rmse`` optionally
    maps the same names to per-sample RMSE (mm) for the tables' RMSE columns. ``tables`` maps a
    caption to the methods it lists, to reproduce the paper's split into Table 1 (input scaling)
    and Table 2 (target scaling + Siamese); by default one table lists all methods. The method
    with the lowest median tip error in a table is set in bold, as in the paper.
    Returns ``{'summary': {name: {n, tip_mm, rmse_mm}}, 'tukey': [rows of tukey_table]}``.
    """
    if not errors:
        raise ValueError('compare_methods needs at least one method')
    names = list(errors)
    rmse = dict(rmse or {})
    unknown = sorted(set(rmse) - set(names))
    if unknown:
        raise ValueError(f'rmse given for methods without tip errors: {unknown}')
    tables = dict(tables or {'All methods': names})
    for caption, members in tables.items():
        missing = [m for m in members if m not in errors]
        if missing:
            raise ValueError(f'table {caption!r} lists unknown methods {missing}')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {k: _summary(errors[k], rmse.get(k)) for k in names}
    rows = tukey_table(errors)
    plots.boxplot(out / FIGURE, [errors[k] for k in names], names, xlabel='method',
                  ylabel='tip error [mm]', title=f'{title}: tip error')
    md = [f'# {title}', '']
    for caption, members in tables.items():
        md += _table(caption, members, summary)
    md += ['### Tukey HSD on the tip error (appendix "Significance Test")', '']
    if rows:
        md += ['| A | B | mean diff A−B [mm] | 95 % CI [mm] | p-value | significant |',
               '|---|---|---:|---:|---:|:---:|']
        md += [f'| {r["a"]} | {r["b"]} | {r["mean_diff_mm"]:.2f} | '
               f'[{r["ci_low_mm"]:.2f}, {r["ci_high_mm"]:.2f}] | {_p(r["pvalue"])} | '
               f'{"yes" if r["significant"] else "no"} |' for r in rows]
    else:
        md.append('(needs at least two methods with two or more finite tip errors)')
    md += ['', f'![tip errors]({FIGURE})', '']
    (out / MARKDOWN).write_text('\n'.join(md))
    result = {'summary': summary, 'tukey': rows}
    (out / JSON).write_text(json.dumps(result, indent=2) + '\n')
    return result
