"""Baselines the learned models are compared with (issue 2 §4), saved as JSON (no pickle).

- :class:`~edgefbg_ros.baselines.modefield.ModeFieldBaseline` — the classical
  mode-field-dislocation method (docs/physics.md §2);
- :class:`~edgefbg_ros.baselines.ridge.RidgeBaseline` — ridge regression on the full spectra.

Both are fitted from a :class:`edgefbg_ros.data.dataset.load.Dataset` and offer
``predict(spectra [N, 3, 125]) -> points [N, 21, 3]`` (m), like every predictor.
"""

from __future__ import annotations

import json
from pathlib import Path

from edgefbg_ros.baselines.modefield import ModeFieldBaseline, ModeFieldConfig
from edgefbg_ros.baselines.ridge import RidgeBaseline, RidgeConfig
from edgefbg_ros.errors import ConfigError, ModelContractError

METHODS = {'modefield': (ModeFieldBaseline, ModeFieldConfig),
           'ridge': (RidgeBaseline, RidgeConfig)}
"""Method name (the ``kind`` field of the JSON file) → (model class, config class)."""
FORMAT = 'edgefbg-baseline/1'


def fit_baseline(method: str, ds, **config):
    """Fit baseline ``method`` on data set ``ds``; ``config`` overrides the config defaults."""
    if method not in METHODS:
        raise ConfigError(f'unknown baseline method {method!r}; choose from {sorted(METHODS)}')
    model_cls, config_cls = METHODS[method]
    return model_cls.fit(ds, config_cls(**config))


def save_predictor(model, path: str | Path, **provenance) -> Path:
    """Write a fitted baseline as JSON; ``provenance`` (e.g. the data set hash) is kept."""
    d = {'format': FORMAT, **model.to_dict(), 'provenance': provenance}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d) + '\n')
    return path


def load_predictor(path: str | Path):
    """Load a baseline JSON written by :func:`save_predictor` into its predictor class."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelContractError(f'{path}: not a readable baseline JSON ({exc})') from None
    if not isinstance(d, dict) or d.get('format') != FORMAT:
        raise ModelContractError(f'{path}: not an edgefbg baseline file (format must be '
                                 f'{FORMAT!r})')
    kind = d.get('kind')
    if kind not in METHODS:
        raise ModelContractError(f'{path}: unknown baseline kind {kind!r}')
    try:
        return METHODS[kind][0].from_dict(d)
    except (KeyError, TypeError) as exc:
        raise ModelContractError(f'{path}: incomplete {kind} baseline ({exc!r})') from None


__all__ = ['METHODS', 'ModeFieldBaseline', 'ModeFieldConfig', 'RidgeBaseline', 'RidgeConfig',
           'fit_baseline', 'load_predictor', 'save_predictor']
