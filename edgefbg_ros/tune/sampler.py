"""Sampler and pruner of the Hyperband search (seed §2.1, docs/tuning.md).

The paper tunes with Keras Tuner's Hyperband; here Optuna's ``HyperbandPruner`` (reduction
factor 3, resource = epochs from ``min_epochs`` to ``max_epochs``) prunes trials that the
training loop reports on after every epoch, and a random sampler draws configurations as the
paper's Hyperband does (TPE by option). Differences from Keras Tuner, accepted here: pruned
trials stop instead of being resumed, and the trial count is set by ``--trials`` rather than by
the bracket sizes (ros2_ml_ecosystem.md §5.2).
"""

from __future__ import annotations

import os
import zlib

import optuna

from edgefbg_ros.errors import ConfigError

SAMPLERS = ('random', 'tpe')


class TrialSeededRandomSampler(optuna.samplers.RandomSampler):
    """Random sampling whose draws depend only on (seed, trial number, parameter name).

    A plain seeded ``RandomSampler`` gives every worker, and every restart of a worker, the same
    stream, so parallel or resumed searches would evaluate the same configurations again.
    Trial numbers are unique in a study, so keying the stream on them makes every trial's
    configuration distinct across workers and reproducible from the seed.
    """

    def __init__(self, seed: int = 0) -> None:
        super().__init__(seed=seed)
        self._base_seed = int(seed)

    def sample_independent(self, study, trial, param_name, param_distribution):
        """Draw ``param_name`` from a generator seeded by (seed, trial number, name)."""
        key = zlib.crc32(f'{self._base_seed}/{trial.number}/{param_name}'.encode())
        return optuna.samplers.RandomSampler(seed=key).sample_independent(
            study, trial, param_name, param_distribution)


def make_sampler(kind: str, seed: int) -> optuna.samplers.BaseSampler:
    """``random`` (the paper's Hyperband) or ``tpe``.

    TPE is seeded with (seed, process id) so that parallel workers do not propose identical
    start-up configurations; with several workers a TPE search is not bit-reproducible anyway.
    ``constant_liar`` keeps concurrent workers from piling onto one point.
    """
    if kind == 'random':
        return TrialSeededRandomSampler(seed)
    if kind == 'tpe':
        return optuna.samplers.TPESampler(seed=(seed * 100_003 + os.getpid()) % 2**31,
                                          constant_liar=True)
    raise ConfigError(f"unknown sampler {kind!r}; choose 'random' or 'tpe'")


def make_pruner(min_epochs: int, max_epochs: int) -> optuna.pruners.HyperbandPruner:
    """Optuna's Hyperband with reduction factor 3 over epochs (Keras Tuner's ``factor=3``)."""
    if not 1 <= min_epochs <= max_epochs:
        raise ConfigError(f'need 1 <= --min-epochs <= --max-epochs, got {min_epochs}, '
                          f'{max_epochs}')
    return optuna.pruners.HyperbandPruner(min_resource=min_epochs, max_resource=max_epochs,
                                          reduction_factor=3)
