"""What a finished or running trial of a Hyperband search is, in one place (docs/tuning.md).

Optuna knows COMPLETE, PRUNED, FAIL, RUNNING and WAITING. The search adds two labels on top,
read from the trial's user attributes: ``REJECTED`` (a sampled configuration that cannot be
built, ended PRUNED before any training, ``space.RejectedConfig``) and ``DIVERGED`` (a
run with no finite validation score, ended PRUNED). The progress lines, the trial counts that
stop a worker and the reports all label trials through :func:`state_label`.
"""

from __future__ import annotations

import copy

import optuna
from optuna.trial import TrialState

from edgefbg_ros.learn.train_config import TrainConfig

REJECTED = 'REJECTED'
DIVERGED = 'DIVERGED'
REJECTED_ATTR = 'rejected'
"""User attribute of a rejected trial: why its configuration cannot be built."""
DIVERGED_ATTR = 'diverged'
"""User attribute of a diverged trial: its last score and why training stopped."""
LABELS = ('COMPLETE', 'PRUNED', DIVERGED, REJECTED, 'FAIL', 'RUNNING', 'WAITING')
"""Every label :func:`state_label` returns, in the order reports list them."""
TRAINED_LABELS = ('COMPLETE', 'PRUNED', DIVERGED)
"""Labels of trials that trained (and so spent budget)."""


def state_label(t: optuna.trial.FrozenTrial) -> str:
    """``REJECTED``, ``DIVERGED`` or Optuna's state name."""
    if REJECTED_ATTR in t.user_attrs:
        return REJECTED
    if DIVERGED_ATTR in t.user_attrs:
        return DIVERGED
    return t.state.name


def is_trained(t: optuna.trial.FrozenTrial) -> bool:
    """COMPLETE, or pruned by Hyperband after training (not rejected before it)."""
    return t.state == TrialState.COMPLETE or (
        t.state == TrialState.PRUNED and state_label(t) != REJECTED)


def trial_counts(study: optuna.Study) -> dict[str, int]:
    """Trained / complete / pruned / rejected / failed / running / waiting trials.

    ``pruned`` excludes rejected configurations (which never trained) and includes diverged
    runs (which did).
    """
    trials = study.get_trials(deepcopy=False)
    c = {'trained': sum(is_trained(t) for t in trials)}
    c['complete'] = sum(t.state == TrialState.COMPLETE for t in trials)
    c['rejected'] = sum(state_label(t) == REJECTED for t in trials)
    c['pruned'] = sum(t.state == TrialState.PRUNED for t in trials) - c['rejected']
    for state in (TrialState.FAIL, TrialState.RUNNING, TrialState.WAITING):
        c[state.name.lower()] = sum(t.state == state for t in trials)
    return c


def trial_config(t: optuna.trial.FrozenTrial) -> TrainConfig:
    """The full configuration a trial trained (stored with the trial)."""
    return TrainConfig.from_dict(copy.deepcopy(t.user_attrs['config']))


def trial_line(t: optuna.trial.FrozenTrial) -> str:
    """One progress line: label, score, epochs, training time, MACs and ORT latency."""
    ua = t.user_attrs
    value = f' {t.value:.3f} mm' if t.value is not None else ''
    cost = f", {ua['macs'] / 1e6:.1f} MMACs" if 'macs' in ua else ''
    ms = f", {ua['ort_ms']:.3f} ms" if 'ort_ms' in ua else ''
    return (f"trial {t.number}: {state_label(t).lower()}{value} after {ua.get('epochs', 0)} "
            f"epochs ({ua.get('train_s', 0):.0f} s{cost}{ms})")
