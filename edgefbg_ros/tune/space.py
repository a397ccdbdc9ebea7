"""The three search spaces of the paper's Hyperband search (seed §2.1, Tables A1–A3) on Optuna.

Each stage is a function ``(trial, base) -> TrainConfig`` that asks ``trial`` for the
hyperparameters of its table and writes them into a copy of ``base`` (everything a table does
not list stays as in ``base``), so every sampled configuration is a complete ``TrainConfig``
that ``edgefbg train --config`` accepts unchanged.

- ``layers`` (Table A1): seven Conv1D layers with one kernel size 2..10, channels 8..256 step 8
  per layer, per-layer max pooling yes/no with size 2..3, dropout 0–0.3 step 0.1, SGDW/AdamW,
  learning rate {1e-1..1e-4}, weight decay {1e-1..1e-5}, momentum 0–0.9 step 0.1.
- ``training`` (Table A2): the layers of ``base`` fixed (the stage-1 winner); dropout, five
  optimizers, learning rate, weight decay, momentum, and the loss among the table's six. The
  data preprocessing (input one-dim / multi-dim z-scaling x target M1–M4) is not sampled: the
  paper runs one search per preprocessing choice, three times each (``PREPROCESSING``,
  ``REPEATS``), and so does ``edgefbg tune --stage training``.
- ``siamese`` (Table A3): the Siamese network of Fig. 5 on the layers and preprocessing of
  ``base``, trained with RMSprop (§3); α 0–1, δ 0.1–5, M 0.5–1, rho 0.5–0.9, momentum 0.5–0.9.

Choices the tables leave open: momentum is asked for only when the sampled optimizer uses it
(SGDW; SGDW and RMSprop in Table A2) so that parameter importances are not diluted by dead
parameters; a pool size is asked for only where pooling is switched on; learning rate and
weight decay are categorical exactly as listed (Keras Tuner ``Choice``), stepped ranges are
stepped floats/ints (Keras Tuner ``Float``/``Int`` with ``step``).

Configurations that cannot be built (pooling or 'valid' convolutions shrinking the sequence
below one element, see ``ArchSpec.validate``) are rejected *before* any training by raising
``RejectedConfig``, a subclass of ``optuna.TrialPruned``: the trial ends PRUNED with no
intermediate values and a ``rejected`` user attribute naming the problem, which is rejection
sampling of the table's space (Keras Tuner likewise discards a model that fails to build). With
the default 'same' (ceil-mode) padding every Table A1 configuration builds; the rejection
matters for ``conv_padding``/``pool_padding`` 'valid'.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import optuna
import yaml

from edgefbg_ros.errors import ConfigError
from edgefbg_ros.learn.train_config import (
    INPUT_SCALINGS,
    LOSSES,
    PAPER_TARGET_SCALINGS,
    ArchSpec,
    ConvLayer,
    OptimConfig,
    TrainConfig,
)
from edgefbg_ros.tune.states import REJECTED_ATTR


@dataclass(frozen=True)
class SearchSpace:
    """The ranges of Tables A1–A3 (the defaults).

    ``(low, high, step)`` for stepped ranges, ``(low, high)`` for integer ranges, tuples of
    choices otherwise.

    A YAML file of some of these keys (``edgefbg tune --space``) narrows the search, e.g. for a
    CPU budget or a CI test; a study records its space and refuses to continue with another.
    """

    n_conv: int = 7
    """Conv1D layers in stage 1 (§2.1: "the number of conv1D layers is set to seven")."""
    kernel: tuple = (2, 10)
    channels: tuple = (8, 256, 8)
    pool_size: tuple = (2, 3)
    dropout: tuple = (0.0, 0.3, 0.1)
    lr: tuple = (0.1, 0.01, 0.001, 0.0001)
    weight_decay: tuple = (0.1, 0.01, 0.001, 0.0001, 0.00001)
    momentum: tuple = (0.0, 0.9, 0.1)
    layer_optimizers: tuple = ('sgdw', 'adamw')
    training_optimizers: tuple = ('sgdw', 'adamw', 'rmsprop', 'adadelta', 'adamax')
    losses: tuple = LOSSES
    """mean absolute / squared / squared-log error, Huber, mean absolute percentage error,
    cosine similarity."""
    alpha: tuple = (0.0, 1.0, 0.1)
    delta: tuple = (0.1, 5.0, 0.1)
    margin: tuple = (0.5, 1.0, 0.1)
    rho: tuple = (0.5, 0.9, 0.1)
    siamese_momentum: tuple = (0.5, 0.9, 0.1)

    def to_dict(self) -> dict:
        """JSON/YAML-safe dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}


TABLES = SearchSpace()
"""The paper's search space."""


def load_space(path: str | Path | None) -> SearchSpace:
    """``TABLES`` with the keys of a YAML file replaced; unknown keys raise ConfigError."""
    if path is None:
        return TABLES
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f'{path}: not a readable search-space YAML ({exc})') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: a search space is a mapping of keys, got '
                          f'{type(data).__name__}')
    known = {f.name for f in dataclasses.fields(SearchSpace)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f'{path}: unknown search-space keys {unknown}; known: {sorted(known)}')
    return dataclasses.replace(TABLES, **{k: tuple(v) if isinstance(v, list) else v
                                          for k, v in data.items()})


SIAMESE_HEAD = 1344
"""Dense units of the Siamese regression arm (§2.4), used when ``base`` has none."""
SIAMESE_LR = 1e-4
"""RMSprop learning rate of the paper's Siamese (§3); Table A3 does not search it."""

PREPROCESSING = tuple((i, t) for i in INPUT_SCALINGS for t in PAPER_TARGET_SCALINGS)
"""Stage-2 data preprocessing choices, one search each (Table A2 caption)."""
REPEATS = 3
"""Stage-2 searches per preprocessing choice ("we repeat each hyperparameter search three
times", §2.1)."""

PAPER_LAYERS = {'kernel': 10, 'channels': (176, 120, 48, 96, 48, 232, 224),
                'pools': (0, 2, 2, 0, 2, 0, 3)}
"""The paper's stage-1 winner (Fig. 3): pooling 2, 2, 2, 3 after conv 2, 3, 5, 7."""


class RejectedConfig(optuna.TrialPruned):
    """A sampled configuration that cannot be built; the trial is ended before training."""


def _stepped(trial: optuna.Trial, name: str, spec: tuple[float, float, float]) -> float:
    low, high, step = spec
    return round(trial.suggest_float(name, low, high, step=step), 6)


def _choice(trial: optuna.Trial, name: str, choices) -> object:
    return trial.suggest_categorical(name, list(choices))


def _optimizer(trial: optuna.Trial, base: OptimConfig, names, space: SearchSpace
               ) -> OptimConfig:
    """Optimizer, learning rate, weight decay and (where used) momentum of Tables A1–A2."""
    name = _choice(trial, 'optimizer', names)
    optim = OptimConfig(name=name, lr=_choice(trial, 'lr', space.lr),
                        weight_decay=_choice(trial, 'weight_decay', space.weight_decay),
                        momentum=0.0, rho=base.rho)
    if name in ('sgdw', 'rmsprop'):
        optim.momentum = _stepped(trial, 'momentum', space.momentum)
    return optim


def suggest_layers(trial: optuna.Trial, base: TrainConfig,
                   space: SearchSpace = TABLES) -> TrainConfig:
    """Stage 1, Table A1: seven conv layers, pooling, dropout and an SGDW/AdamW optimizer."""
    cfg = copy.deepcopy(base)
    kernel = trial.suggest_int('kernel', *space.kernel)
    c_low, c_high, c_step = space.channels
    layers = []
    for i in range(1, space.n_conv + 1):
        channels = trial.suggest_int(f'channels_{i}', c_low, c_high, step=c_step)
        pool = 0
        if _choice(trial, f'pool_{i}', (False, True)):
            pool = trial.suggest_int(f'pool_size_{i}', *space.pool_size)
        layers.append(ConvLayer(channels=channels, kernel=kernel, pool=pool))
    cfg.arch.conv = layers
    cfg.arch.dropout = _stepped(trial, 'dropout', space.dropout)
    cfg.optim = _optimizer(trial, base.optim, space.layer_optimizers, space)
    return cfg


def suggest_training(trial: optuna.Trial, base: TrainConfig,
                     space: SearchSpace = TABLES) -> TrainConfig:
    """Stage 2, Table A2: layers fixed from ``base``; dropout, optimizer and loss sampled."""
    cfg = copy.deepcopy(base)
    cfg.arch.dropout = _stepped(trial, 'dropout', space.dropout)
    cfg.optim = _optimizer(trial, base.optim, space.training_optimizers, space)
    cfg.loss.name = _choice(trial, 'loss', space.losses)
    return cfg


def as_siamese(base: TrainConfig) -> TrainConfig:
    """The Siamese version of a plain configuration (§2.4, Fig. 5, §3).

    Same layers and preprocessing; the feature extractor has no dropout (Fig. 5 caption), the
    regression arm gets Dense(1344) + Sigmoid unless ``base`` already sets one, and the
    optimizer is RMSprop at lr 1e-4 unless ``base`` already is an RMSprop Siamese.
    """
    cfg = copy.deepcopy(base)
    if cfg.model != 'siamese':
        cfg.model = 'siamese'
        cfg.arch.dropout = 0.0
        cfg.arch.head_hidden = cfg.arch.head_hidden or SIAMESE_HEAD
    if cfg.optim.name != 'rmsprop':
        cfg.optim = OptimConfig('rmsprop', SIAMESE_LR, 0.0, cfg.optim.momentum, cfg.optim.rho)
    return cfg


def suggest_siamese(trial: optuna.Trial, base: TrainConfig,
                    space: SearchSpace = TABLES) -> TrainConfig:
    """Stage 3, Table A3: the Siamese loss (α, δ, M of Eq. 2) and RMSprop's rho and momentum."""
    cfg = as_siamese(base)
    cfg.siamese.alpha = _stepped(trial, 'alpha', space.alpha)
    cfg.siamese.delta = _stepped(trial, 'delta', space.delta)
    cfg.siamese.margin = _stepped(trial, 'margin', space.margin)
    cfg.optim.rho = _stepped(trial, 'rho', space.rho)
    cfg.optim.momentum = _stepped(trial, 'momentum', space.siamese_momentum)
    return cfg


STAGES: dict[str, Callable[..., TrainConfig]] = {
    'layers': suggest_layers, 'training': suggest_training, 'siamese': suggest_siamese,
}


def suggest(stage: str, trial: optuna.Trial, base: TrainConfig,
            space: SearchSpace = TABLES) -> TrainConfig:
    """Sample one configuration of ``stage``; raise ``RejectedConfig`` if it cannot be built."""
    if stage not in STAGES:
        raise ValueError(f'unknown stage {stage!r}; choose one of {", ".join(STAGES)}')
    cfg = STAGES[stage](trial, base, space)
    try:
        cfg.validate()
    except ValueError as exc:
        trial.set_user_attr(REJECTED_ATTR, str(exc))
        raise RejectedConfig(f'configuration rejected before training: {exc}') from exc
    return cfg


def paper_layer_params(optim: OptimConfig, dropout: float) -> dict[str, object]:
    """Stage-1 parameters that reproduce the paper's architecture (for ``enqueue_trial``).

    ``optim`` and ``dropout`` fill the Table A1 entries the paper does not report.
    """
    params: dict[str, object] = {'kernel': PAPER_LAYERS['kernel']}
    for i, (ch, pool) in enumerate(zip(PAPER_LAYERS['channels'], PAPER_LAYERS['pools']), 1):
        params[f'channels_{i}'] = ch
        params[f'pool_{i}'] = pool > 1
        if pool > 1:
            params[f'pool_size_{i}'] = pool
    params.update(dropout=dropout, optimizer=optim.name, lr=optim.lr,
                  weight_decay=optim.weight_decay)
    if optim.name in ('sgdw', 'rmsprop'):
        params['momentum'] = optim.momentum
    return params


def arch_macs(arch: ArchSpec, input_scaling: str = 'zscore1d') -> int:
    """Multiply-accumulates of one forward pass of one sample (batch 1), counted analytically.

    ``sum_i L_i * C_in,i * C_out,i * k`` over the conv layers, where ``L_i`` is the conv's
    output length (the input length for 'same' padding, ``L_in - k + 1`` for 'valid'), plus
    ``F * H + H * 63`` (or ``F * 63`` without a hidden layer) for the dense head on the
    flattened ``F``-long feature vector, plus ``(3*125)^2`` for the whitening matmul of
    multi-dimensional z-scaling (Eq. 1). Biases, Sigmoid, BatchNorm, pooling and the inverse
    target scaling are element-wise and not counted. This is the regression path that the ONNX
    file runs (one arm of a Siamese).
    """
    lengths_in = [arch.length, *arch.lengths()[:-1]]
    macs, c_in = 0, arch.in_channels
    for layer, n_in in zip(arch.conv, lengths_in):
        n_out = n_in if arch.conv_padding == 'same' else n_in - layer.kernel + 1
        macs += n_out * c_in * layer.channels * layer.kernel
        c_in = layer.channels
    features = arch.feature_dim()
    if arch.head_hidden:
        macs += features * arch.head_hidden + arch.head_hidden * arch.outputs
    else:
        macs += features * arch.outputs
    if input_scaling == 'zscore_multi':
        macs += (arch.in_channels * arch.length) ** 2
    return int(macs)
