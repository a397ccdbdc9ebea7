"""Training configuration: dataclasses with documented defaults, YAML/dict round trip, presets.

One ``TrainConfig`` describes a whole run (architecture, optimizer, loss, Siamese settings,
scaling, budget). The tuner (``edgefbg tune``) samples the same objects and writes them as YAML
that ``edgefbg train --config`` reads unchanged.

Where the paper (seed §2–§3, Tables A1–A3) is silent, the defaults follow what its authors
evidently did with Keras:

- Conv1D ``padding='same'`` and max pooling ``padding='same'`` (ceil mode). With Keras' default
  ``'valid'`` convolutions the paper's seven kernel-10 layers and four poolings cannot fit in
  125 bins; with ``'same'`` everywhere the flattened feature vector of the paper CNN is
  224 x 6 = 1344, exactly the width of the Siamese Dense(1344) layer of §2.4.
- Batch size 128 (not stated; the issue's bare-loop measurement used 64–256).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from edgefbg_ros.contract import (
    BINS,
    INPUT_SCALINGS,
    POINTS,
    SPECTRA_PER_SAMPLE,
    TARGET_SCALINGS,
)

CURVATURE_TARGET = 'curvature_bishop'
"""The project's physics-structured target space (``integrator.CurvatureDecoder``)."""
TARGET_SPACES = TARGET_SCALINGS
"""Every ``target_scaling`` a model file may declare (docs/design.md §4)."""
PAPER_TARGET_SCALINGS = tuple(t for t in TARGET_SPACES if t != CURVATURE_TARGET)
"""The paper's target scalings (what ``edgefbg tune`` searches one study per)."""
OPTIMIZERS = ('sgdw', 'adamw', 'rmsprop', 'adadelta', 'adamax')
LOSSES = ('mae', 'mse', 'msle', 'huber', 'mape', 'cosine')
PADDINGS = ('same', 'valid')
MODELS = ('cnn', 'siamese')
PRECISIONS = ('auto', 'fp32', 'bf16')
ACTIVATIONS = ('sigmoid', 'relu', 'silu')
"""Nonlinearities of the conv blocks and the hidden head layer: the paper's Sigmoid, ReLU, and
SiLU (x·sigmoid(x), Ramachandran et al. 2017). Each exports to ONNX operators that
``onnx_graph`` runs (Sigmoid; Relu; Sigmoid and Mul)."""


@dataclass
class ConvLayer:
    """One Conv1D block: Conv1D(channels, kernel) -> Sigmoid (or ``ArchSpec.activation``) -> BN.

    BatchNorm is followed by MaxPool(pool) where ``pool`` > 1.

    ``pool`` 0 or 1 means no pooling after this layer (Table A1's per-layer "choice of max
    pooling").
    """

    channels: int
    kernel: int = 10
    pool: int = 0


def _paper_layers() -> list[ConvLayer]:
    channels = (176, 120, 48, 96, 48, 232, 224)
    pools = (0, 2, 2, 0, 2, 0, 3)
    return [ConvLayer(c, 10, p) for c, p in zip(channels, pools)]


@dataclass
class ArchSpec:
    """The configurable CNN of the paper's Fig. 3 / Table A1.

    Defaults are the paper's best configuration: 7 Conv1D layers, kernel 10, channels
    176, 120, 48, 96, 48, 232, 224, max pooling 2, 2, 2, 3 after conv 2, 3, 5, 7, each conv
    followed by Sigmoid then BatchNorm, dropout, then a linear layer to 21 x 3.
    ``head_hidden`` > 0 inserts Dense(head_hidden) + Sigmoid before the output layer (the
    Siamese regression arm of Fig. 5 uses 1344).
    ``activation`` replaces every Sigmoid of the regressor (``ACTIVATIONS``); the Siamese
    similarity arm keeps its Sigmoid (it is a probability).
    """

    conv: list[ConvLayer] = field(default_factory=_paper_layers)
    dropout: float = 0.1
    """Dropout before the output layer (Table A1 range 0–0.3; the paper does not report its
    chosen value; 0.1 is used here)."""
    head_hidden: int = 0
    conv_padding: str = 'same'
    pool_padding: str = 'same'
    in_channels: int = SPECTRA_PER_SAMPLE
    length: int = BINS
    outputs: int = POINTS * 3
    activation: str = 'sigmoid'
    """The paper's Sigmoid by default. It saturates after every conv; with ``silu`` the
    default's configuration learned faster at equal steps and cost (models/README.md, session
    15's ablation: 34.6 against 38.7 mm validation RMSE after 30 min)."""

    def lengths(self) -> list[int]:
        """Sequence length after each conv block (after its pooling), without validating."""
        out, n = [], self.length
        for layer in self.conv:
            if self.conv_padding == 'valid':
                n = n - layer.kernel + 1
            if layer.pool > 1:
                n = -(-n // layer.pool) if self.pool_padding == 'same' else n // layer.pool
            out.append(n)
        return out

    def feature_dim(self) -> int:
        """Length of the flattened feature vector (channels of the last conv x its length)."""
        return self.conv[-1].channels * self.lengths()[-1]

    def validate(self) -> ArchSpec:
        """Raise ValueError naming the problem if this architecture cannot be built.

        Rejects (up front, as Table A1's search needs) any configuration whose convolutions or
        poolings would shrink the sequence below one element.
        """
        if not self.conv:
            raise ValueError('architecture needs at least one conv layer')
        if self.conv_padding not in PADDINGS or self.pool_padding not in PADDINGS:
            raise ValueError(f'padding must be one of {PADDINGS}, got conv '
                             f'{self.conv_padding!r}, pool {self.pool_padding!r}')
        if self.activation not in ACTIVATIONS:
            raise ValueError(f'activation must be one of {ACTIVATIONS}, got {self.activation!r}')
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f'dropout must be in [0, 1), got {self.dropout}')
        if self.head_hidden < 0:
            raise ValueError(f'head_hidden must be >= 0, got {self.head_hidden}')
        n = self.length
        for i, layer in enumerate(self.conv, 1):
            if layer.channels < 1 or layer.kernel < 1 or layer.pool < 0:
                raise ValueError(f'conv layer {i}: channels, kernel must be >= 1 and pool >= 0, '
                                 f'got {layer}')
            if self.conv_padding == 'valid':
                n = n - layer.kernel + 1
                if n < 1:
                    raise ValueError(f'conv layer {i} (kernel {layer.kernel}, valid padding) '
                                     f'shrinks the sequence below 1')
            if layer.pool > 1:
                if layer.pool > n and self.pool_padding == 'valid':
                    raise ValueError(f'pooling {layer.pool} after conv layer {i} shrinks the '
                                     f'sequence of length {n} below 1')
                n = -(-n // layer.pool) if self.pool_padding == 'same' else n // layer.pool
        return self


@dataclass
class OptimConfig:
    """Optimizer of Tables A1–A2. Weight decay is decoupled for every optimizer (see optim.py).

    ``momentum`` is used by SGDW and RMSprop, ``rho`` by RMSprop (Keras' name for torch's
    ``alpha``) and Adadelta. Defaults are the paper's §3 Siamese settings.
    """

    name: str = 'rmsprop'
    lr: float = 1e-4
    weight_decay: float = 0.0
    momentum: float = 0.9
    rho: float = 0.7


@dataclass
class LossConfig:
    """Regression loss of Table A2 (used by the plain CNN; the Siamese uses ``SiameseConfig``).

    ``delta`` is the Huber threshold (Keras default 1.0).
    """

    name: str = 'huber'
    delta: float = 1.0


@dataclass
class SiameseConfig:
    """Siamese loss (Eq. 2) and pair labelling (§2.4). Defaults from §3: M 0.5, α 0.7, δ 2.2.

    The Siamese regression arm's Dense(1344) is ``ArchSpec.head_hidden``.

    Pairs whose shape RMSE is below the ``low_pct`` percentile are genuine (label 0); pairs
    within ±``band`` (relative) of the ``high_pct`` percentile are imposters (label 1).
    """

    margin: float = 0.5
    alpha: float = 0.7
    """Weight of the contrastive term; the regression term gets ``1 - alpha``. The two are in
    different units: the contrastive term lies in [0, 1] (~0.25 in training), the regression
    term in the target's loss units, mm for ``curvature_bishop`` (~12 for two arms). There the
    paper's 0.7 leaves the contrastive term ~3 % of the loss and 0.2 and 0.6 train alike
    (session 10); ~0.98 weighs the two terms about equally."""
    delta: float = 2.2
    low_pct: float = 1.0
    high_pct: float = 25.0
    band: float = 0.01
    percentile_pairs: int = 200_000
    """Random pairs used to estimate the percentiles (all N² pairs are ~10^9 for 40k)."""
    genuine_k: int = 8
    """Nearest neighbours per sample searched (KD-tree) for genuine partners."""
    genuine_from: str = 'any'
    """Where a genuine partner may come from: ``any`` sample (the paper), only
    ``other_sessions`` (recordings other than the anchor's), or only ``other_setups`` (lab
    days other than the anchor's; needs several setups). Below the 1st percentile, the
    nearest shapes of a sample are its own recording's neighbours 10 ms away, so with ``any``
    the contrastive term learns what is constant within a recording; ``other_sessions`` asks
    the encoder to map one shape to one feature whatever the recording's nuisances, and
    ``other_setups`` whatever the day's routing and connectors (issue 15 item 3)."""
    imposter_tries: int = 200
    """Random partners drawn per sample when searching imposters in the band."""
    partner_grad: bool = True
    """Backpropagate through the partner's arm too (the paper's Siamese: a step costs two
    samples' forward and backward). ``False`` runs the partner forward only, as a fixed
    reference the anchor's features are pulled to or pushed from: a step cost 1.4 CNN steps
    instead of 1.9 (models/README.md, session 15), and the partner's regression term no longer
    trains (the anchor's does)."""


@dataclass
class CurvatureConfig:
    """The ``curvature_bishop`` target space (issue 15 item 2; ``integrator.py``).

    The head predicts the two Bishop curvature components at ``stations`` points equally
    spaced from the base to the last marker; a natural cubic spline carries them to
    ``segments`` exact arcs that are integrated into the markers. 9 stations are 4 per plane
    gap of the 5 sensing planes: room for what bend loss beyond a plane tells.
    """

    stations: int = 9
    segments: int = 60

    def validate(self) -> CurvatureConfig:
        """ValueError unless there are >= 2 stations and >= 1 segment."""
        if self.stations < 2 or self.segments < 1:
            raise ValueError(f'curvature: need stations >= 2 and segments >= 1, got '
                             f'{self.stations}, {self.segments}')
        return self


LR_SCHEDULES = ('constant', 'plateau')
SELECT_ON = {'rmse': 'val_rmse_mm', 'tip_median': 'val_tip_median_mm'}
"""``TrainConfig.select_on`` names and the history column each one reads."""
SETUP_GROUPS = ('known_setups', 'new_setups')
"""History columns ``val_tip_median_<group>_mm`` (``trainer.setup_groups``): validation
samples of setups that epoch 1's training data hold, and of the others."""


def setup_group_column(group: str) -> str:
    """The history column of a `SETUP_GROUPS` group's validation tip median (mm)."""
    return f'val_tip_median_{group}_mm'
INIT_SCALINGS = ('source', 'refit')
GENUINE_FROM = ('any', 'other_sessions', 'other_setups')


@dataclass
class TrainConfig:
    """A whole training run. ``model`` is ``cnn`` (plain regression) or ``siamese`` (Fig. 5)."""

    model: str = 'cnn'
    arch: ArchSpec = field(default_factory=ArchSpec)
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(
        name='adamw', lr=1e-3, weight_decay=1e-4, momentum=0.0))
    loss: LossConfig = field(default_factory=LossConfig)
    siamese: SiameseConfig = field(default_factory=SiameseConfig)
    input_scaling: str = 'zscore1d'
    input_noise_floor: float = 0.0
    """``zscore_multi`` only: c of the regularized whitening ``U (D + c σ²)^-1/2 U^T``, σ² the
    spectra's noise variance estimated from consecutive spectra (``scaling.py``); 0 (default):
    the paper's Eq. 1. A direction of the spectra that carries noise alone is scaled to
    variance 1 / (1 + c) instead of 1."""
    target_scaling: str = 'M4'
    """``M1``..``M4`` (the paper's) or ``curvature_bishop`` (curvature integrated in the
    graph, settings in ``curvature``)."""
    curvature: CurvatureConfig = field(default_factory=CurvatureConfig)
    epochs: int = 100
    batch_size: int = 128
    patience: int = 10
    """Early stopping: epochs without a better validation score (``select_on``) before
    stopping."""
    select_on: str = 'rmse'
    """The validation score that picks the best epoch (``model.pt``), counts early stopping's
    and the plateau schedule's bad epochs: ``rmse`` (default; the paper's Hyperband objective,
    the global RMSE over markers 1..20 in mm) or ``tip_median`` (the median tip error in mm,
    the figure the product is judged by). Why: continuing the default (session 17) the
    validation RMSE rose 25.70 -> 27.50 mm over 11 epochs while the validation tip median fell
    25.26 -> 23.32 mm, and the test sets followed the tip median; selecting on the RMSE kept
    epoch 1 and halved the learning rate twice (epochs 6, 10) while the tip still improved.
    ``result.json``'s ``best_val_rmse_mm`` stays the RMSE of the selected epoch."""
    lr_schedule: str = 'constant'
    """``constant`` or ``plateau``: multiply the learning rate by ``lr_factor`` after
    ``lr_patience`` epochs without a better validation score (``select_on``; Keras'
    ReduceLROnPlateau, the usual companion of EarlyStopping; the paper does not name a
    schedule)."""
    lr_factor: float = 0.5
    lr_patience: int = 3
    min_lr: float = 1e-6
    warmup_steps: int = 0
    """Linear learning-rate warm-up over the run's first ``warmup_steps`` optimizer steps
    (``optim.lr`` x k / ``warmup_steps`` at step k; 0: none), for runs started with
    ``init_from``: a fresh Adam's bias-corrected first steps move every weight by about
    ``lr``. Measured (session 14, the default's stream continued at 3e-5 from a state annealed
    to 1e-6, validation RMSE 27.19 mm): 500 steps of warm-up gave 28.53 / 28.70 mm after
    epochs 1 / 2 against 29.07 / 28.68 without, so most of such a continuation's first-epoch
    loss comes from the higher rate itself, not from the optimizer's start. Warm-up
    overrides ``lr_schedule`` while it lasts; a resumed run continues it."""
    ema_decay: float = 0.0
    """Polyak averaging of the regressor's weights (``torch.optim.swa_utils.AveragedModel``
    with an exponential average): after every optimizer step ``avg = d * avg + (1 - d) * w``;
    validation, the best state, ``model.pt`` and the export use the average, the optimizer
    keeps stepping the raw weights (``val_rmse_raw_mm`` in the history scores those). 0
    (default): off. Why: at lr 3e-5 the default's validation RMSE moved by up to 3 mm from one
    epoch to the next (session 16's continuation: 27.0, 27.6, 28.8, 28.8, 25.7 mm), the
    weights wander around a minimum and a test scores wherever the last epoch stopped; the
    average sits nearer its centre. 0.999 averages over about 1,000 steps (2.4 epochs of the
    default's stream)."""
    seed: int = 0
    device: str = 'cpu'
    max_minutes: float | None = None
    threads: int = 0
    """torch intra-op threads; 0 leaves torch's default."""
    precision: str = 'auto'
    """``bf16``: mixed-precision training (``torch.autocast``, fp32 weights and losses);
    about 2.5x faster on CPUs with AMX/AVX512-BF16, several times slower where emulated.
    ``auto`` (default): bf16 only where the device has it natively, else fp32
    (``precision.resolve_precision``; the choice is logged and kept in ``result.json``).
    Validation and export stay fp32."""
    init_from: str | None = None
    """Run directory whose best weights initialise the feature extractor (e.g. Siamese
    fine-tuning from a plain CNN), or an exported ``.onnx`` model (fine-tuning the shipped
    model on another fiber); matching tensors are copied, the rest stay random."""
    init_scaling: str = 'source'
    """With ``init_from``: ``source`` (default) keeps the source's input scaling where it is of
    the configured kind, so the run starts as the source model (more data of the *same*
    sensor); ``refit`` fits it on the new training data, what a *new sensor* needs: fine-tuning
    session 12's whitening CNN on 5 min of never-seen sensor 3, its own whitening gave 133.1 mm
    (tip median), a refitted one 61.2; the z-scored shipped model 58.8 and 48.2 (one run each,
    benchmarks/bench_finetune.py, session 13)."""

    def validate(self) -> TrainConfig:
        """Raise ValueError naming the first invalid field."""
        checks = [('model', self.model, MODELS), ('input_scaling', self.input_scaling,
                  INPUT_SCALINGS), ('target_scaling', self.target_scaling, TARGET_SPACES),
                  ('optim.name', self.optim.name, OPTIMIZERS), ('loss.name', self.loss.name,
                  LOSSES)]
        for name, value, allowed in checks:
            if value not in allowed:
                raise ValueError(f'{name} must be one of {allowed}, got {value!r}')
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f'ema_decay must be in [0, 1), got {self.ema_decay}')
        if not self.input_noise_floor >= 0.0:
            raise ValueError(f'input_noise_floor must be >= 0, got {self.input_noise_floor}')
        if self.input_noise_floor > 0 and self.input_scaling != 'zscore_multi':
            raise ValueError(f'input_noise_floor applies to input_scaling zscore_multi only, '
                             f'not {self.input_scaling!r}')
        if self.warmup_steps < 0:
            raise ValueError(f'warmup_steps must be >= 0, got {self.warmup_steps}')
        if self.select_on not in SELECT_ON:
            raise ValueError(f'select_on must be one of {tuple(SELECT_ON)}, '
                             f'got {self.select_on!r}')
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f'lr_schedule must be one of {LR_SCHEDULES}, '
                             f'got {self.lr_schedule!r}')
        if not 0.0 < self.lr_factor < 1.0 or self.lr_patience < 0:
            raise ValueError('lr_factor must be in (0, 1) and lr_patience >= 0')
        if self.init_scaling not in INIT_SCALINGS:
            raise ValueError(f'init_scaling must be one of {INIT_SCALINGS}, '
                             f'got {self.init_scaling!r}')
        if self.precision not in PRECISIONS:
            raise ValueError(f'precision must be one of {PRECISIONS}, got {self.precision!r}')
        if self.epochs < 1 or self.batch_size < 1 or self.patience < 1:
            raise ValueError('epochs, batch_size and patience must be >= 1')
        if self.optim.lr <= 0:
            raise ValueError(f'optim.lr must be > 0, got {self.optim.lr}')
        if not 0.0 <= self.siamese.alpha <= 1.0:
            raise ValueError(f'siamese.alpha must be in [0, 1], got {self.siamese.alpha}')
        if self.siamese.genuine_from not in GENUINE_FROM:
            raise ValueError(f'siamese.genuine_from must be one of {GENUINE_FROM}, '
                             f'got {self.siamese.genuine_from!r}')
        if self.siamese.delta <= 0:
            raise ValueError(f'siamese.delta must be > 0, got {self.siamese.delta}')
        self.arch.validate()
        self.curvature.validate()
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (YAML/JSON-safe)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict``; unknown keys raise ValueError naming them."""
        return _from_dict(cls, data)


def _from_dict(cls, data):
    if not isinstance(data, dict):
        raise ValueError(f'{cls.__name__}: expected a mapping, got {type(data).__name__}')
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f'{cls.__name__}: unknown keys {unknown}')
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        sub = _NESTED.get((cls, name))
        if sub is ConvLayer:
            if not isinstance(value, list):
                raise ValueError(f'{cls.__name__}.{name}: expected a list of layers, '
                                 f'got {value!r}')
            value = [_from_dict(ConvLayer, v) for v in value]
        elif sub is not None:
            value = _from_dict(sub, value)
        else:
            _check_scalar(f'{cls.__name__}.{name}', value, hints.get(name))
        kwargs[name] = value
    return cls(**kwargs)


_SCALARS = {int: 'an integer', float: 'a number', bool: 'true or false', str: 'a string'}


def _check_scalar(where: str, value, hint) -> None:
    """ValueError when a YAML value cannot be what the field's annotation says."""
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union,
                                                                    types.UnionType) else (hint,)
    if value is None and type(None) in options:
        return
    simple = [t for t in options if t in _SCALARS]
    if not simple or len(simple) != len([t for t in options if t is not type(None)]):
        return
    ok = any((t is float and isinstance(value, (int, float)) and not isinstance(value, bool))
             or (t is int and isinstance(value, int) and not isinstance(value, bool))
             or (t in (bool, str) and isinstance(value, t)) for t in simple)
    if not ok:
        want = ' or '.join(_SCALARS[t] for t in simple)
        raise ValueError(f'{where} must be {want}, got {value!r}')


_NESTED = {(TrainConfig, 'arch'): ArchSpec, (TrainConfig, 'optim'): OptimConfig,
           (TrainConfig, 'loss'): LossConfig, (TrainConfig, 'siamese'): SiameseConfig,
           (TrainConfig, 'curvature'): CurvatureConfig, (ArchSpec, 'conv'): ConvLayer}


def save_config(config: TrainConfig, path: str | Path) -> Path:
    """Write ``config`` as YAML."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    return path


def load_config(path_or_preset: str | Path) -> TrainConfig:
    """Read a YAML written by ``save_config`` (or name a preset: ``paper``, ...)."""
    name = str(path_or_preset)
    if name in PRESETS and not Path(name).exists():
        return preset(name)
    path = Path(path_or_preset)
    if not path.is_file():
        raise FileNotFoundError(f'config {name!r} is neither a file nor a preset '
                                f'({", ".join(PRESETS)})')
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f'{path}: not a valid YAML configuration ({first})') from None
    try:
        return TrainConfig.from_dict(data).validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{path}: {exc}') from None


def _paper() -> TrainConfig:
    """Plain CNN, paper architecture, one-dim z-scaling, M4 (the paper's best plain setting).

    The paper does not report the optimizer chosen in step 2 for the plain CNN; AdamW at
    lr 1e-3 with Huber loss is used (Huber is what the authors' public code trains with),
    halved on a validation plateau of 3 epochs (Keras' ReduceLROnPlateau).
    """
    return TrainConfig(lr_schedule='plateau')


def _paper_siamese() -> TrainConfig:
    """Siamese network with the paper's §3 settings, one-dim z-scaling and M4.

    RMSprop lr 1e-4, momentum 0.9, rho 0.7; M 0.5, α 0.7, δ 2.2; Dense(1344) regression arm;
    the learning rate halved on a validation plateau as for ``paper``.
    """
    return TrainConfig(model='siamese', arch=ArchSpec(dropout=0.0, head_hidden=1344),
                       optim=OptimConfig(name='rmsprop', lr=1e-4, weight_decay=0.0,
                                             momentum=0.9, rho=0.7), lr_schedule='plateau')


def _paper_siamese_xsess() -> TrainConfig:
    """``paper_siamese`` with genuine partners from other recordings only (not in the paper).

    See ``SiameseConfig.genuine_from``: the contrastive term then rewards features that one
    shape keeps across recordings, the invariance a never-seen session needs.
    """
    cfg = _paper_siamese()
    cfg.siamese.genuine_from = 'other_sessions'
    return cfg


def _tiny() -> TrainConfig:
    """A narrow CNN for CI smoke runs: same layer pattern, 8–16 channels, kernel 5."""
    layers = [ConvLayer(c, 5, p) for c, p in zip((8, 8, 8, 16, 8, 16, 16),
                                                 (0, 2, 2, 0, 2, 0, 3))]
    return TrainConfig(arch=ArchSpec(conv=layers, dropout=0.1), epochs=2, batch_size=64,
                       patience=2, siamese=SiameseConfig(percentile_pairs=20_000))


def _tiny_siamese() -> TrainConfig:
    """The ``tiny`` CNN as a Siamese network with the §3 loss settings (CI smoke runs)."""
    cfg = _tiny()
    cfg.model = 'siamese'
    cfg.arch.dropout = 0.0
    cfg.arch.head_hidden = 64
    cfg.optim = OptimConfig(name='rmsprop', lr=1e-3, weight_decay=0.0, momentum=0.9, rho=0.7)
    return cfg


def _finetune() -> TrainConfig:
    """Training settings for continuing a trained model on new recordings.

    A new fiber, more days: AdamW at 3e-4, the rate the shipped CNN lineage trained at
    (``models/configs/cnn24_multi_silu.yaml``), halved on a plateau, no early stopping before
    the epochs or ``--max-minutes`` end. ``train --init-from MODEL.onnx`` without ``--config``
    puts the file's own network into it (``init_source.config_from_source``); alone it is the
    paper's network with these settings.
    """
    return TrainConfig(optim=OptimConfig(name='adamw', lr=3e-4, weight_decay=1e-4,
                                         momentum=0.0), patience=100, lr_schedule='plateau')


PRESETS = {'paper': _paper, 'paper_siamese': _paper_siamese,
           'paper_siamese_xsess': _paper_siamese_xsess, 'tiny': _tiny,
           'tiny_siamese': _tiny_siamese, 'finetune': _finetune}


def preset(name: str) -> TrainConfig:
    """A named configuration (``PRESETS``): ``paper`` (plain CNN), ``paper_siamese``, ...."""
    if name not in PRESETS:
        raise ValueError(f'unknown preset {name!r}; choose one of {", ".join(PRESETS)}')
    return PRESETS[name]().validate()
