"""Reports of a Hyperband search: trial table, summary, Pareto table, best config, figures.

Everything is rebuilt from the Optuna storage, so any worker (or ``edgefbg tune --report-only``)
can write it at any time; files are replaced atomically.

- ``trials.csv``: one row per trial of every study (state, score, epochs, time, MACs, ORT ms,
  parameters).
- ``summary.md``: budget used, trial counts, the best trials, for stage ``training`` the best
  score per preprocessing choice over its repeats, and the accuracy-vs-latency table.
- ``pareto.csv``: the completed trials no other completed trial beats in both validation RMSE
  and batch-1 onnxruntime latency, with speed-up and accuracy relative to the paper CNN (the
  stage-1 reference trial) where the study has one.
- ``best_config.yaml``: the best trial's full configuration, which ``edgefbg train --config``
  reads unchanged; ``fast_config.yaml``: the most accurate trial at least ``FAST_SPEEDUP`` x
  faster than the paper CNN and within ``FAST_TOLERANCE`` of its RMSE, if there is one.
- ``figures/<study>_{history,importances,intermediate}.png`` via
  ``optuna.visualization.matplotlib``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import warnings
from pathlib import Path

import optuna
import yaml
from optuna.trial import TrialState

from edgefbg_ros.learn.train_config import ArchSpec
from edgefbg_ros.tune.states import (
    DIVERGED_ATTR,
    LABELS,
    REJECTED_ATTR,
    TRAINED_LABELS,
    state_label,
    trial_config,
)

FAST_SPEEDUP = 5.0
FAST_TOLERANCE = 0.10
TOP = 10


def arch_str(arch: ArchSpec) -> str:
    """Compact layer notation: ``k10 176 120/p2 48/p2 ...`` (``/pN`` = max pooling N)."""
    layers = ' '.join(f'{c.channels}/p{c.pool}' if c.pool > 1 else str(c.channels)
                      for c in arch.conv)
    head = f' h{arch.head_hidden}' if arch.head_hidden else ''
    kernels = {c.kernel for c in arch.conv}
    k = f'k{kernels.pop()}' if len(kernels) == 1 else 'k' + ','.join(
        str(c.kernel) for c in arch.conv)
    return f'{k} {layers}{head} d{arch.dropout:g}'


def trial_rows(studies) -> list[dict]:
    """One flat dict per trial of every study."""
    rows = []
    for study in studies:
        label = study.user_attrs.get('edgefbg.label', {})
        for t in study.get_trials(deepcopy=False):
            ua = t.user_attrs
            arch = trial_config(t).arch if 'config' in ua else None
            last = t.intermediate_values[t.last_step] if t.last_step is not None else None
            rows.append({
                'study': study.study_name, 'number': t.number, 'state': state_label(t),
                'value_mm': ua.get('full_budget_mm', t.value),
                'last_reported_mm': last, 'epochs': ua.get('epochs', 0),
                'best_epoch': ua.get('best_epoch'), 'train_s': ua.get('train_s'),
                'macs': ua.get('macs'), 'ort_ms': ua.get('ort_ms'),
                'reference': ua.get('reference', ''), 'arch': arch_str(arch) if arch else '',
                'input_scaling': label.get('input_scaling', ''),
                'target_scaling': label.get('target_scaling', ''),
                'repeat': label.get('repeat', ''), 'worker': ua.get('worker', ''),
                'params': json.dumps(t.params, sort_keys=True, default=str),
                'note': ua.get(REJECTED_ATTR) or ua.get(DIVERGED_ATTR) or '',
                'duration_s': t.duration.total_seconds() if t.duration else None,
                'start': t.datetime_start, 'end': t.datetime_complete,
            })
    return rows


def _full_budget(rows: list[dict]) -> list[dict]:
    """Trials with a full-budget score and a latency: COMPLETE, or pruned at the last rung."""
    return [r for r in rows if r['ort_ms'] is not None and r['value_mm'] is not None]


def pareto(rows: list[dict]) -> list[dict]:
    """Full-budget trials not beaten by another in both RMSE and latency, fastest first."""
    done = sorted(_full_budget(rows), key=lambda r: (r['ort_ms'], r['value_mm']))
    front, best = [], float('inf')
    for r in done:
        if r['value_mm'] < best:
            front.append(r)
            best = r['value_mm']
    return front


def reference_row(rows: list[dict]) -> dict | None:
    """The completed paper-CNN reference trial, if any."""
    refs = [r for r in rows if r['reference'] and r['state'] == 'COMPLETE']
    return min(refs, key=lambda r: r['value_mm']) if refs else None


def pick_fast(rows: list[dict], ref: dict | None) -> dict | None:
    """The most accurate completed trial that is fast and accurate enough.

    At least ``FAST_SPEEDUP`` x faster than ``ref`` and within ``FAST_TOLERANCE`` of its RMSE.
    """
    if ref is None:
        return None
    ok = [r for r in _full_budget(rows) if ref['ort_ms'] / r['ort_ms'] >= FAST_SPEEDUP
          and r['value_mm'] <= (1 + FAST_TOLERANCE) * ref['value_mm']]
    return min(ok, key=lambda r: r['value_mm']) if ok else None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    tmp.write_text(text)
    os.replace(tmp, path)


def _csv(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction='ignore')
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _fmt(v, spec: str = '.3f') -> str:
    return '-' if v is None or v == '' else format(v, spec)


def _md_table(header: list[str], lines: list[list[str]]) -> str:
    out = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    out += ['| ' + ' | '.join(map(str, line)) + ' |' for line in lines]
    return '\n'.join(out)


def _pareto_md(front: list[dict], ref: dict | None, fast: dict | None) -> str:
    lines = []
    for r in front:
        speed = _fmt(ref['ort_ms'] / r['ort_ms'], '.1f') + 'x' if ref else '-'
        acc = _fmt(r['value_mm'] / ref['value_mm'], '.2f') if ref else '-'
        lines.append([f"{r['study']}#{r['number']}", _fmt(r['value_mm']), _fmt(r['ort_ms']),
                      _fmt(r['macs'] / 1e6, '.2f'), speed, acc, r['epochs'],
                      r['arch'] + (' (paper)' if r['reference'] else '')
                      + (' (pruned at the last rung)' if r['state'] == 'PRUNED' else '')])
    text = _md_table(['trial', 'val RMSE mm', 'ORT ms (batch 1)', 'MMACs', 'speed-up vs paper',
                      'RMSE / paper', 'epochs', 'architecture'], lines)
    if ref is None:
        return text + '\n\nNo completed paper-CNN reference trial in these studies.\n'
    text += (f"\n\nPaper CNN (trial {ref['study']}#{ref['number']}, same data and budget): "
             f"{ref['value_mm']:.3f} mm, {ref['ort_ms']:.3f} ms, "
             f"{ref['macs'] / 1e6:.2f} MMACs.\n")
    if fast is None:
        return text + (f'No completed trial is >= {FAST_SPEEDUP:g}x faster than the paper CNN '
                       f'within {FAST_TOLERANCE:.0%} of its RMSE.\n')
    return text + (f"Pick: trial {fast['study']}#{fast['number']} ({fast['arch']}) is "
                   f"{ref['ort_ms'] / fast['ort_ms']:.1f}x faster than the paper CNN at "
                   f"{fast['value_mm']:.3f} mm ({fast['value_mm'] / ref['value_mm']:.2f}x its "
                   f"RMSE): `fast_config.yaml`.\n")


def _save_trial_config(study_by_name: dict, row: dict, path: Path, what: str) -> None:
    t = study_by_name[row['study']].trials[row['number']]
    header = (f"# {what}: trial {row['study']}#{row['number']}, validation RMSE "
              f"{row['value_mm']:.4f} mm after {row['epochs']} epochs ({row['arch']}).\n"
              f'# Reproduce with: edgefbg train --data DATA --config {path.name} -o RUN_DIR\n')
    _atomic_write(path, header + yaml.safe_dump(trial_config(t).to_dict(), sort_keys=False))


def _readable(ax) -> None:
    """Log scale when scores span a decade (diverging trials), no per-trial legend."""
    values = [y for line in ax.get_lines() for y in line.get_ydata() if y > 0]
    values += [y for coll in ax.collections for _, y in coll.get_offsets() if y > 0]
    if values and max(values) > 10 * min(values):
        ax.set_yscale('log')
    legend = ax.get_legend()
    if legend is not None and len(legend.get_texts()) > 8:
        legend.remove()


def write_figures(study: optuna.Study, out_dir: Path) -> dict[str, str]:
    """Optimization history, parameter importances and intermediate values of a study.

    Skips what a study cannot plot yet (e.g. importances need two completed trials).
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as vis

    out_dir.mkdir(parents=True, exist_ok=True)
    done, plots = {}, {'history': vis.plot_optimization_history,
                       'importances': vis.plot_param_importances,
                       'intermediate': vis.plot_intermediate_values}
    for name, plot in plots.items():
        path = out_dir / f'{study.study_name}_{name}.png'
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                ax = plot(study)
            first = ax.flat[0] if hasattr(ax, 'flat') else ax
            if name != 'importances':
                _readable(first)
            fig = first.figure
            fig.set_size_inches(9, 5)
            fig.tight_layout()
            fig.savefig(path, dpi=100)
            done[name] = str(path)
        except (ValueError, RuntimeError, ZeroDivisionError) as exc:
            done[name] = f'skipped: {exc}'
        finally:
            plt.close('all')
    return done


def _budget(rows: list[dict]) -> dict:
    trained = [r for r in rows if r['state'] in TRAINED_LABELS]
    starts = [r['start'] for r in rows if r['start'] is not None]
    ends = [r['end'] for r in rows if r['end'] is not None]
    span = (max(ends) - min(starts)).total_seconds() if starts and ends else 0.0
    return {'epochs': sum(r['epochs'] or 0 for r in trained),
            'trial_s': sum(r['duration_s'] or 0 for r in rows), 'span_s': span}


def _preprocessing_md(rows: list[dict]) -> str:
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if r['state'] == 'COMPLETE' and r['input_scaling']:
            key = (r['input_scaling'], r['target_scaling'], r['repeat'])
            groups.setdefault(key, []).append(r['value_mm'])
    per = {}
    for (inp, tgt, _), vals in groups.items():
        per.setdefault((inp, tgt), []).append(min(vals))
    lines = [[inp, tgt, _fmt(min(v)), _fmt(sum(v) / len(v)), len(v)]
             for (inp, tgt), v in sorted(per.items())]
    return _md_table(['input scaling', 'target scaling', 'best of repeats mm',
                      'mean of repeat bests mm', 'repeats with a result'], lines)


def write_reports(studies, opts, storage: str) -> dict[str, str]:
    """Write every report of the module docstring under ``opts.run_dir``; return the paths."""
    run = Path(opts.run_dir)
    rows = trial_rows(studies)
    out: dict[str, str] = {}
    columns = list(rows[0]) if rows else ['study', 'number', 'state']
    _atomic_write(run / 'trials.csv', _csv(rows, columns))
    out['trials'] = str(run / 'trials.csv')
    front, ref = pareto(rows), reference_row(rows)
    fast = pick_fast(rows, ref)
    _atomic_write(run / 'pareto.csv', _csv(front, columns))
    out['pareto'] = str(run / 'pareto.csv')
    by_name = {s.study_name: s for s in studies}
    done = sorted((r for r in rows if r['state'] == 'COMPLETE'), key=lambda r: r['value_mm'])
    if done:
        _save_trial_config(by_name, done[0], run / 'best_config.yaml', 'best configuration')
        out['best_config'] = str(run / 'best_config.yaml')
    if fast is not None:
        _save_trial_config(by_name, fast, run / 'fast_config.yaml',
                           f'>= {FAST_SPEEDUP:g}x faster than the paper CNN')
        out['fast_config'] = str(run / 'fast_config.yaml')
    for s in studies:
        if any(t.state == TrialState.COMPLETE for t in s.get_trials(deepcopy=False)):
            for k, v in write_figures(s, run / 'figures').items():
                out[f'figure_{s.study_name}_{k}'] = v
    counts = {k: sum(r['state'] == k for r in rows) for k in LABELS}
    b = _budget(rows)
    text = [f'# Hyperband search, stage `{opts.stage}`', '',
            f'- storage: `{storage}`; studies: {", ".join(f"`{n}`" for n in by_name)}',
            f'- data: {", ".join(map(str, opts.data))}; split `{opts.split}` (seed '
            f'{opts.split_seed}); objective: best validation RMSE in mm',
            f'- Hyperband: epochs {opts.min_epochs}..{opts.max_epochs}, reduction factor 3; '
            f'sampler `{opts.sampler}` (seed {opts.seed}); device `{opts.device}`',
            f"- budget used: {b['span_s'] / 60:.1f} min wall (first start to last end), "
            f"{b['trial_s'] / 60:.1f} min in trials summed over workers, {b['epochs']} epochs",
            '- trials: ' + ', '.join(f'{v} {k.lower()}' for k, v in counts.items()), '',
            f'## Best {min(TOP, len(done))} trials', '']
    text.append(_md_table(
        ['trial', 'val RMSE mm', 'epochs', 'MMACs', 'ORT ms', 'architecture', 'parameters'],
        [[f"{r['study']}#{r['number']}", _fmt(r['value_mm']), r['epochs'],
          _fmt(r['macs'] / 1e6, '.2f'), _fmt(r['ort_ms']), r['arch'], f"`{r['params']}`"]
         for r in done[:TOP]]))
    if opts.stage == 'training':
        text += ['', '## Best score per preprocessing choice', '', _preprocessing_md(rows)]
    text += ['', '## Accuracy vs latency (Pareto front of full-budget trials)', '',
             _pareto_md(front, ref, fast)]
    _atomic_write(run / 'summary.md', '\n'.join(text) + '\n')
    out['summary'] = str(run / 'summary.md')
    return out
