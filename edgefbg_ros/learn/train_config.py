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
    INPUT_NORMALIZATIONS,
    INPUT_SCALINGS,
    POINTS,
    SPECTRA_PER_SAMPLE,
    TARGET_SCALINGS,
)
from edgefbg_ros.errors import ConfigError, ParameterError
from edgefbg_ros.params import check_fields, doc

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
GENUINE_FROM = ('any', 'other_sessions', 'other_setups')
ACTIVATIONS = ('sigmoid', 'relu', 'silu')
SPLINE_PRIOR, PCA_PRIOR = 'spline', 'pca'
SHAPE_PRIORS = (SPLINE_PRIOR, PCA_PRIOR)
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

    channels: int = field(metadata=doc('output channels', ge=1))
    kernel: int = field(default=10, metadata=doc('kernel width (bins)', ge=1))
    pool: int = field(default=0, metadata=doc('max-pooling window; 0 or 1 = none', ge=0))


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
    dropout: float = field(default=0.1, metadata=doc(
        'dropout before the output layer', ge=0, lt=1))
    """Dropout before the output layer (Table A1 range 0–0.3; the paper does not report its
    chosen value; 0.1 is used here)."""
    head_hidden: int = field(default=0, metadata=doc(
        'width of a hidden Dense layer (and activation) before the output layer; 0 = none',
        ge=0))
    conv_padding: str = field(default='same', metadata=doc(
        'Conv1D padding', choices=PADDINGS))
    pool_padding: str = field(default='same', metadata=doc(
        'max-pooling padding (same: ceil mode)', choices=PADDINGS))
    in_channels: int = SPECTRA_PER_SAMPLE
    length: int = BINS
    outputs: int = POINTS * 3
    activation: str = field(default='sigmoid', metadata=doc(
        'nonlinearity of the conv blocks and the hidden head layer', choices=ACTIVATIONS))
    """The paper's Sigmoid by default. It saturates after every conv; with ``silu`` the
    default's configuration learned faster at equal steps and cost (models/README.md, the
    30-minute SiLU ablation, runs ``abl_sigmoid`` and ``abl_silu``)."""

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
        """Raise :class:`ConfigError` naming the problem if this architecture cannot be built.

        The fields' own ranges (:func:`check_fields`), then what depends on the whole stack:
        rejects (up front, as Table A1's search needs) any configuration whose convolutions or
        poolings would shrink the sequence below one element.
        """
        if not self.conv:
            raise ConfigError('architecture needs at least one conv layer')
        check_fields(self, named='{}')
        n = self.length
        for i, layer in enumerate(self.conv, 1):
            check_fields(layer, named=f'conv layer {i}: {{}}')
            if self.conv_padding == 'valid':
                n = n - layer.kernel + 1
                if n < 1:
                    raise ConfigError(f'conv layer {i} (kernel {layer.kernel}, valid padding) '
                                      f'shrinks the sequence below 1')
            if layer.pool > 1:
                if layer.pool > n and self.pool_padding == 'valid':
                    raise ConfigError(f'pooling {layer.pool} after conv layer {i} shrinks the '
                                      f'sequence of length {n} below 1')
                n = -(-n // layer.pool) if self.pool_padding == 'same' else n // layer.pool
        return self


@dataclass
class OptimConfig:
    """Optimizer of Tables A1–A2. Weight decay is decoupled for every optimizer (see optim.py).

    ``momentum`` is used by SGDW and RMSprop, ``rho`` by RMSprop (Keras' name for torch's
    ``alpha``) and Adadelta. Defaults are the paper's §3 Siamese settings.
    """

    name: str = field(default='rmsprop', metadata=doc('optimizer', choices=OPTIMIZERS))
    lr: float = field(default=1e-4, metadata=doc('learning rate', gt=0))
    weight_decay: float = 0.0
    momentum: float = 0.9
    rho: float = 0.7


@dataclass
class LossConfig:
    """Regression loss of Table A2 (used by the plain CNN; the Siamese uses ``SiameseConfig``).

    ``delta`` is the Huber threshold (Keras default 1.0).
    """

    name: str = field(default='huber', metadata=doc('regression loss', choices=LOSSES))
    delta: float = 1.0


@dataclass
class SiameseConfig:
    """Siamese loss (Eq. 2) and pair labelling (§2.4). Defaults from §3: M 0.5, α 0.7, δ 2.2.

    The Siamese regression arm's Dense(1344) is ``ArchSpec.head_hidden``.

    Pairs whose shape RMSE is below the ``low_pct`` percentile are genuine (label 0); pairs
    within ±``band`` (relative) of the ``high_pct`` percentile are imposters (label 1).
    """

    margin: float = 0.5
    alpha: float = field(default=0.7, metadata=doc(
        'weight of the contrastive term (the regression term gets 1 - alpha)', ge=0, le=1))
    """Weight of the contrastive term; the regression term gets ``1 - alpha``. The two are in
    different units: the contrastive term lies in [0, 1], the regression term in the target's
    loss units, mm for ``curvature_bishop``. There the paper's 0.7 leaves the contrastive term
    a small part of the loss, and an alpha near 1 is needed to weigh the two about equally
    (models/README.md, "The contrastive weight, diagnosed": the loss terms at alpha 0.2, 0.6
    and 0.98)."""
    delta: float = field(default=2.2, metadata=doc(
        "threshold of Eq. 2's modified Huber regression term", gt=0))
    low_pct: float = 1.0
    high_pct: float = 25.0
    band: float = 0.01
    percentile_pairs: int = 200_000
    """Random pairs used to estimate the percentiles (all N² pairs are ~10^9 for 40k)."""
    genuine_k: int = 8
    """Nearest neighbours per sample searched (KD-tree) for genuine partners."""
    genuine_from: str = field(default='any', metadata=doc(
        'where a genuine partner may come from', choices=GENUINE_FROM))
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
    reference the anchor's features are pulled to or pushed from: a step costs less (its
    cost in CNN steps with and without: benchmarks/README.md, Training, ``bench_train.py
    --model siamese --partner-no-grad``), and the partner's regression term no longer trains
    (the anchor's does)."""


@dataclass
class CurvatureConfig:
    """The ``curvature_bishop`` target space (issue 15 item 2; ``integrator.py``).

    The head predicts the two Bishop curvature components at ``stations`` points equally
    spaced from the base to the last marker; a natural cubic spline carries them to
    ``segments`` exact arcs that are integrated into the markers. 9 stations are 4 per plane
    gap of the 5 sensing planes: room for what bend loss beyond a plane tells. With ``prior``
    ``pca`` the head predicts ``components`` coefficients of the station fields that the
    training shapes take instead (issue 36 item 2; ``integrator.PriorCurvatureDecoder``).
    """

    stations: int = field(default=9, metadata=doc(
        'curvature stations from the base to the last marker', ge=2))
    segments: int = field(default=60, metadata=doc(
        'constant-curvature arcs integrated into the markers', ge=1))
    prior: str = field(default=SPLINE_PRIOR, metadata=doc(
        'what the head predicts: the stations themselves (spline) or a code of a field '
        'fitted on the training shapes (pca: a learned shape prior)', choices=SHAPE_PRIORS))
    components: int = field(default=8, metadata=doc(
        'with prior pca: the code length (leading components of the training fields)', ge=1))

    def validate(self) -> CurvatureConfig:
        """:class:`ParameterError` unless the fields are in range.

        That is >= 2 stations, >= 1 segment, and a pca code no longer than the station values
        it spans.
        """
        check_fields(self, named='curvature.{}')
        if self.prior == PCA_PRIOR and self.components > 2 * self.stations:
            raise ParameterError(f'curvature.components {self.components} exceeds the '
                                 f'{2 * self.stations} station values it codes '
                                 f'(curvature.stations {self.stations})')
        return self


@dataclass
class TemporalConfig:
    """The recent past (docs/design.md §4; ``temporal.TemporalRegressor``).

    ``frames`` > 1 puts a causal filter over the last ``frames`` frames' features between the
    CNN and its head: a model of the recent past, exported with a recurrent state that the
    node resets after a gap of ``reset_after_ms``. Training then draws chunks of ``chunk``
    consecutive frames of a recording. 1 (default): the 3-spectra model. At the twin's 100 Hz,
    11 frames are the current one and 100 ms before it.
    """

    frames: int = field(default=1, metadata=doc(
        'frames the causal filter reads, the current one included; 1 = none', ge=1))
    reset_after_ms: float = field(default=50.0, metadata=doc(
        'a stamp step longer than this starts the past again', gt=0))
    chunk: int = field(default=32, metadata=doc(
        'consecutive frames per training chunk', ge=2))
    freeze_norm: bool = True
    """BatchNorm normalizes with its running statistics while training (they are not updated).
    A batch is a few chunks of a few recordings, whose frames are alike: statistics of such a
    batch move the running ones off what the network was trained on."""

    @property
    def enabled(self) -> bool:
        """Whether the model reads a past."""
        return self.frames > 1

    def validate(self) -> TemporalConfig:
        """:class:`ParameterError` naming a field out of its range."""
        check_fields(self, named='temporal.{}')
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


@dataclass
class TrainConfig:
    """A whole training run. ``model`` is ``cnn`` (plain regression) or ``siamese`` (Fig. 5)."""

    model: str = field(default='cnn', metadata=doc('network', choices=MODELS))
    arch: ArchSpec = field(default_factory=ArchSpec)
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(
        name='adamw', lr=1e-3, weight_decay=1e-4, momentum=0.0))
    loss: LossConfig = field(default_factory=LossConfig)
    siamese: SiameseConfig = field(default_factory=SiameseConfig)
    input_scaling: str = field(default='zscore1d', metadata=doc(
        'input scaling (docs/design.md §4)', choices=INPUT_SCALINGS))
    input_normalization: str = field(default='none', metadata=doc(
        'per-frame normalization before the input scaling', choices=INPUT_NORMALIZATIONS))
    """``frame``: each spectrum divided by its own mean count (times the training spectra's),
    so a lab day's source power, connector loss and spectrometer gain, which multiply every
    bin alike, cancel (``scaling.py``; docs/design.md §4); ``none`` (default): the paper's raw
    counts."""
    input_noise_floor: float = field(default=0.0, metadata=doc(
        'zscore_multi: noise floor c of the regularized whitening', ge=0))
    """``zscore_multi`` only: c of the regularized whitening ``U (D + c σ²)^-1/2 U^T``, σ² the
    spectra's noise variance estimated from consecutive spectra (``scaling.py``); 0 (default):
    the paper's Eq. 1. A direction of the spectra that carries noise alone is scaled to
    variance 1 / (1 + c) instead of 1."""
    target_scaling: str = field(default='M4', metadata=doc(
        'target space (docs/design.md §4)', choices=TARGET_SPACES))
    """``M1``..``M4`` (the paper's) or ``curvature_bishop`` (curvature integrated in the
    graph, settings in ``curvature``)."""
    curvature: CurvatureConfig = field(default_factory=CurvatureConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    epochs: int = field(default=100, metadata=doc('most epochs', ge=1))
    batch_size: int = field(default=128, metadata=doc('samples per optimizer step', ge=1))
    patience: int = field(default=10, metadata=doc(
        'early stopping: epochs without a better validation score', ge=1))
    """Early stopping: epochs without a better validation score (``select_on``) before
    stopping."""
    select_on: str = field(default='rmse', metadata=doc(
        'validation score that picks the best epoch', choices=tuple(SELECT_ON)))
    """The validation score that picks the best epoch (``model.pt``), counts early stopping's
    and the plateau schedule's bad epochs: ``rmse`` (default; the paper's Hyperband objective,
    the global RMSE over markers 1..20 in mm) or ``tip_median`` (the median tip error in mm,
    the figure the product is judged by). Why: continuing the default, the validation RMSE
    rose while the validation tip median fell and the test sets followed the tip median, so
    selecting on the RMSE kept the first epoch and cut the learning rate while the tip still
    improved (models/README.md, "Validation RMSE does not select for the tests' tip error",
    the card of the Siamese file at 7ff84eb). ``result.json``'s ``best_val_rmse_mm`` stays the
    RMSE of the selected epoch."""
    lr_schedule: str = field(default='constant', metadata=doc(
        'learning-rate schedule', choices=LR_SCHEDULES))
    """``constant`` or ``plateau``: multiply the learning rate by ``lr_factor`` after
    ``lr_patience`` epochs without a better validation score (``select_on``; Keras'
    ReduceLROnPlateau, the usual companion of EarlyStopping; the paper does not name a
    schedule)."""
    lr_factor: float = field(default=0.5, metadata=doc(
        'plateau: factor on the learning rate', gt=0, lt=1))
    lr_patience: int = field(default=3, metadata=doc(
        'plateau: epochs without a better validation score before the cut', ge=0))
    min_lr: float = 1e-6
    warmup_steps: int = field(default=0, metadata=doc(
        'optimizer steps of linear learning-rate warm-up; 0 = none', ge=0))
    """Linear learning-rate warm-up over the run's first ``warmup_steps`` optimizer steps
    (``optim.lr`` x k / ``warmup_steps`` at step k; 0: none), for runs started with
    ``init_from``: a fresh Adam's bias-corrected first steps move every weight by about
    ``lr``. On a continuation of an annealed state at a higher rate, most of the first epoch's
    loss came from the higher rate itself, not from the optimizer's start (models/README.md,
    ``warmup_steps`` on ``cont3``'s command). Warm-up overrides ``lr_schedule`` while it
    lasts; a resumed run continues it."""
    ema_decay: float = field(default=0.0, metadata=doc(
        "decay of the exponential average of the regressor's weights; 0 = off", ge=0, lt=1))
    """Polyak averaging of the regressor's weights (``torch.optim.swa_utils.AveragedModel``
    with an exponential average): after every optimizer step ``avg = d * avg + (1 - d) * w``;
    validation, the best state, ``model.pt`` and the export use the average, the optimizer
    keeps stepping the raw weights (``val_rmse_raw_mm`` in the history scores those). 0
    (default): off. Why: even at a low constant rate the validation RMSE moves by millimetres
    from one epoch to the next (models/README.md, the per-epoch validation of ``silu_cont``),
    the weights wander around a minimum and a test scores wherever the last epoch stopped; the
    average sits nearer its centre. 0.999 averages over about 1,000 steps."""
    seed: int = 0
    device: str = 'cpu'
    max_minutes: float | None = None
    threads: int = 0
    """torch intra-op threads; 0 leaves torch's default."""
    precision: str = field(default='auto', metadata=doc(
        'training precision', choices=PRECISIONS))
    """``bf16``: mixed-precision training (``torch.autocast``, fp32 weights and losses);
    faster on CPUs with AMX/AVX512-BF16, several times slower where emulated (what it
    measured: benchmarks/README.md, Training, ``bench_train.py --precision``).
    ``auto`` (default): bf16 only where the device has it natively, else fp32
    (``precision.resolve_precision``; the choice is logged and kept in ``result.json``).
    Validation and export stay fp32."""
    init_from: str | None = None
    """Run directory whose best weights initialise the feature extractor (e.g. Siamese
    fine-tuning from a plain CNN), or an exported ``.onnx`` model (fine-tuning the shipped
    model on another fiber); matching tensors are copied, the rest stay random."""
    init_scaling: str = field(default='source', metadata=doc(
        "with init_from: keep the source model's input scaling or refit it",
        choices=INIT_SCALINGS))
    """With ``init_from``: ``source`` (default) keeps the source's input scaling where it is of
    the configured kind, so the run starts as the source model (more data of the *same*
    sensor); ``refit`` fits it on the new training data, what a *new sensor* needs: fine-tuned
    on a few minutes of a never-seen sensor, a whitening model that kept its own scaling did
    worse than training from scratch (benchmarks/README.md, Accuracy, ``bench_finetune.py``)."""

    def validate(self) -> TrainConfig:
        """Raise :class:`ConfigError` (a ``ValueError``) naming the first invalid field.

        Every field's own range or choices (:func:`check_fields`, sections named
        ``optim.lr`` ...); by hand only the rule between two fields (``input_noise_floor``
        needs ``zscore_multi``) and the architecture's (:meth:`ArchSpec.validate`).
        """
        check_fields(self, named='{}')
        for name in ('optim', 'loss', 'siamese'):
            check_fields(getattr(self, name), named=f'{name}.{{}}')
        if self.input_noise_floor > 0 and self.input_scaling != 'zscore_multi':
            raise ConfigError(f'input_noise_floor applies to input_scaling zscore_multi only, '
                              f'not {self.input_scaling!r}')
        self.arch.validate()
        self.curvature.validate()
        self.temporal.validate()
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (YAML/JSON-safe)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict``; unknown keys raise :class:`ConfigError` naming them."""
        return _from_dict(cls, data)


def _from_dict(cls, data):
    if not isinstance(data, dict):
        raise ConfigError(f'{cls.__name__}: expected a mapping, got {type(data).__name__}')
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f'{cls.__name__}: unknown keys {unknown}')
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        sub = _NESTED.get((cls, name))
        if sub is ConvLayer:
            if not isinstance(value, list):
                raise ConfigError(f'{cls.__name__}.{name}: expected a list of layers, '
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
    """:class:`ParameterError` when a YAML value cannot be what the field's annotation says."""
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
        raise ParameterError(f'{where} must be {want}, got {value!r}')


_NESTED = {(TrainConfig, 'arch'): ArchSpec, (TrainConfig, 'optim'): OptimConfig,
           (TrainConfig, 'loss'): LossConfig, (TrainConfig, 'siamese'): SiameseConfig,
           (TrainConfig, 'curvature'): CurvatureConfig, (TrainConfig, 'temporal'): TemporalConfig,
           (ArchSpec, 'conv'): ConvLayer}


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
        raise ConfigError(f'{path}: not a valid YAML configuration ({first})') from None
    try:
        return TrainConfig.from_dict(data).validate()
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{path}: {exc}') from None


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
        raise ConfigError(f'unknown preset {name!r}; choose one of {", ".join(PRESETS)}')
    return PRESETS[name]().validate()
