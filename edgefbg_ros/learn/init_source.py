"""Where a training run starts from: another run directory or an exported model (``init_from``).

Fine-tuning continues a model, so the new run must see inputs as the source's weights learned
them and must start from the source's whole regressor:

- **input scaling**: the source's own (a run's ``scalers.npz``, an exported model's ``scale_in``
  initializers) is adopted instead of one refitted on the new data, when its kind matches the
  configuration's. A refit shifts every input the pretrained filters see.
- **weights**: tensors are matched by name and shape (`init_weights`). An exported graph keeps
  most weights as named initializers (docs/design.md §4), but the exporter folds a parameter
  that only feeds constant arithmetic into anonymous constants: the curvature decoder's marker
  offsets and base rotation (`integrator.CurvatureDecoder`) are such parameters, and starting
  them from zero put the shipped model at several times its own validation RMSE before its
  first step (8ed43c6, 2026-12-18; docs/experiments/).
  `recover_folded` fits the missing parameters so the torch model reproduces the exported
  graph's output on training spectra (everything else is copied, so the fit is exact to fp32).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from edgefbg_ros.contract import INPUT_NORMALIZATIONS, INPUT_SCALINGS, METADATA_PREFIX
from edgefbg_ros.errors import ConfigError, ModelContractError
from edgefbg_ros.runtime.onnx_model import ShapeModel

from .integrator import PriorCurvatureDecoder
from .run_files import RunFileError, load_scalers, load_torch_file
from .run_predictor import regressor_for
from .scaling import InputScaling
from .train_config import TrainConfig, load_config, preset

EXPORTED_REGRESSOR = 'regressor.'
"""Prefix of the regressor's weights among an exported model's initializers (``ShapeNet``)."""
EXPORTED_INPUT = 'scale_in.'
"""Prefix of the input scaler's initializers (``InputScaler``: ``mean``, ``matrix_t``)."""
FINETUNE_PRESET = 'finetune'
"""The preset whose training settings continue an exported model (``config_from_source``)."""
RECOVERY_TOLERANCE_MM = 1e-2
"""A recovered parameter set that leaves the torch model further than this from the exported
graph (max over markers and samples) is reported as a warning."""


@dataclass
class InitSource:
    """A run directory's or an exported model's regressor tensors and input scaling."""

    path: Path
    state: dict[str, torch.Tensor]
    scaling: InputScaling | None = None
    """The source's own input scaling (what its weights learned on), None if it has none."""
    exported: bool = False
    activation: str | None = None
    """The source regressor's ``ArchSpec.activation`` (files from before it existed: the
    paper's Sigmoid), None where the source does not say (e.g. a foreign ONNX file)."""

    def digest(self) -> str:
        """A hash of the source's tensors and input scaling: what a resumed run must match.

        The path alone does not say what a run started from: a model file replaced at the same
        path (a new shipped default) is another source.
        """
        h = hashlib.sha256()
        arrays = {name: t.detach().cpu().numpy() for name, t in self.state.items()}
        if self.scaling is not None:
            arrays.update(self.scaling.state())
        for name in sorted(arrays):
            h.update(name.encode())
            h.update(np.ascontiguousarray(arrays[name], np.float32).tobytes())
        return h.hexdigest()[:16]

    def scaling_for(self, kind: str, normalization: str = 'none') -> InputScaling | None:
        """The source's scaling where it has ``kind`` and ``normalization`` (a run adopts it)."""
        s = self.scaling
        return s if s is not None and (s.kind, s.normalization) == (kind, normalization) else None


def _read_model(path: Path) -> onnx.ModelProto:
    try:
        return onnx.load(str(path))
    except FileNotFoundError:
        raise
    except Exception as exc:  # protobuf's DecodeError, truncated files
        raise RunFileError(f'{path}: not a readable ONNX model ({type(exc).__name__})') from None


def _exported(path: Path, proto: onnx.ModelProto | None = None) -> InitSource:
    proto = proto if proto is not None else _read_model(path)
    n = len(EXPORTED_REGRESSOR)
    state = {i.name[n:]: torch.from_numpy(numpy_helper.to_array(i).copy())
             for i in proto.graph.initializer if i.name.startswith(EXPORTED_REGRESSOR)}
    return InitSource(path, state, exported_input_scaling(proto), exported=True,
                      activation=_exported_activation(proto))


def _exported_architecture(proto: onnx.ModelProto) -> dict | None:
    """The file's ``edgefbg.architecture`` where it describes a CNN of this package.

    ``activation`` is the paper's Sigmoid for files from before it was recorded; None where
    the metadata are missing, foreign (no ``conv`` layers) or unreadable.
    """
    meta = {p.key: p.value for p in proto.metadata_props}
    try:
        arch = json.loads(meta.get(METADATA_PREFIX + 'architecture', ''))
    except ValueError:
        return None
    if not isinstance(arch, dict) or 'conv' not in arch:
        return None
    return {'activation': 'sigmoid', **arch}


def _exported_activation(proto: onnx.ModelProto) -> str | None:
    arch = _exported_architecture(proto)
    return None if arch is None else arch['activation']


def config_from_source(source: str | Path) -> tuple[TrainConfig, str]:
    """The configuration continuing ``source`` where ``train`` has no ``--config``; and whence.

    A run directory: its own ``config.yaml`` (the run continued as configured). An exported
    ``.onnx``: the ``finetune`` preset's training settings with the file's network, read from
    its docs/design.md §4 metadata (``edgefbg.architecture``: layers, activation and curvature
    stations; ``edgefbg.input_scaling``, ``edgefbg.target_scaling``), trained as a plain
    regression: the file holds the regression arm only, not a Siamese similarity arm. Why: a
    user fine-tuning the shipped model on their fiber has the file, not the YAML it was
    trained from. A file whose metadata do not describe its network, or describe one that
    does not hold every regressor tensor of the file, is refused (ModelContractError naming the
    problem): a guessed network would silently re-initialize what it does not fit.
    """
    path = Path(source)
    if path.suffix != '.onnx':
        config = path / 'config.yaml'
        if not config.is_file():
            raise FileNotFoundError(f'{path}: no config.yaml to continue the run with '
                                    '(pass --config)')
        return load_config(config), f'{config} (the run continued as configured)'
    proto = _read_model(path)
    meta = {p.key.removeprefix(METADATA_PREFIX): p.value for p in proto.metadata_props}
    base = preset(FINETUNE_PRESET).to_dict()
    try:
        arch = _exported_architecture(proto)
        curvature = arch.pop('curvature', base['curvature'])
        temporal = arch.pop('temporal', base['temporal'])
        for key in ('model', 'exported'):
            arch.pop(key, None)
        config = TrainConfig.from_dict({
            **base, 'arch': arch, 'curvature': curvature, 'temporal': temporal,
            'input_scaling': meta.get('input_scaling'),
            'input_normalization': meta.get('input_normalization', 'none'),
            'target_scaling': meta.get('target_scaling')}).validate()
    except (ValueError, TypeError, AttributeError) as exc:
        raise ModelContractError(f'{path}: its metadata do not describe a network this trainer '
                                 f'builds ({METADATA_PREFIX}architecture, input_scaling, '
                                 f'target_scaling: {exc}); pass --config') from None
    _check_fits(config, _exported(path, proto))
    return config, (f"{path}'s network ({METADATA_PREFIX}architecture) with the "
                    f"{FINETUNE_PRESET!r} preset's training settings")


def _check_fits(config: TrainConfig, source: InitSource) -> None:
    """ModelContractError unless ``config``'s regressor holds ``source``'s tensors and shapes."""
    want = regressor_for(config).state_dict()
    bad = sorted(k for k, v in source.state.items() if k not in want or want[k].shape != v.shape)
    if bad or not source.state:
        raise ModelContractError(f'{source.path}: the network its metadata describe does not '
                                 f'hold its weights '
                                 f'({", ".join(bad[:4]) or "no regressor tensors"}); pass '
                                 '--config')


def exported_input_scaling(proto: onnx.ModelProto) -> InputScaling | None:
    """The input scaling inside an exported graph, None where the graph has none.

    Read from its ``scale_in`` initializers (``mean``, ``matrix_t``, and ``frame_reference``
    where ``edgefbg.input_normalization`` is ``frame``) and the ``edgefbg.input_scaling``
    metadata. A file whose normalization is unknown, or says ``frame`` without its reference,
    has none this package can rebuild.
    """
    inits = {i.name.removeprefix(EXPORTED_INPUT): numpy_helper.to_array(i)
             for i in proto.graph.initializer if i.name.startswith(EXPORTED_INPUT)}
    meta = {p.key.removeprefix(METADATA_PREFIX): p.value for p in proto.metadata_props}
    kind, norm = meta.get('input_scaling'), meta.get('input_normalization', 'none')
    if (kind not in INPUT_SCALINGS or norm not in INPUT_NORMALIZATIONS
            or not {'mean', 'matrix_t'} <= inits.keys()
            or (norm == 'frame') != ('frame_reference' in inits)):
        return None
    state = {'input_mean': inits['mean'], 'input_matrix': inits['matrix_t'].T}
    if norm == 'frame':
        state['input_frame_reference'] = inits['frame_reference']
    return InputScaling.from_state(kind, state)


def _run_config(path: Path) -> tuple[TrainConfig | None, InputScaling | None]:
    """A run directory's configuration and own input scaling (None where it lacks them)."""
    config = path / 'config.yaml'
    if not config.exists():
        return None, None
    cfg = load_config(config)
    scalers = path / 'scalers.npz'
    return cfg, (InputScaling.from_state(cfg.input_scaling, load_scalers(scalers))
                 if scalers.exists() else None)


def _run_dir(path: Path) -> InitSource:
    state = load_torch_file(path / 'model.pt')
    cfg, own = _run_config(path)
    return InitSource(path, state, own, activation=None if cfg is None else cfg.arch.activation)


def load_init_source(source: str | Path) -> InitSource:
    """The tensors and input scaling of a run directory (``model.pt``) or a ``.onnx`` file."""
    path = Path(source)
    return _exported(path) if path.suffix == '.onnx' else _run_dir(path)


def source_input_scaling(source: str | Path) -> InputScaling | None:
    """The input scaling of a run directory or ``.onnx`` file alone, without its weights."""
    path = Path(source)
    if path.suffix == '.onnx':
        return exported_input_scaling(_read_model(path))
    return _run_config(path)[1]


def init_weights(model: torch.nn.Module, source: InitSource,
                 activation: str | None = None) -> tuple[int, list[str]]:
    """Copy the source's tensors that fit ``model`` (by name and shape).

    ``activation`` (``model``'s ``ArchSpec.activation``) other than the source's is refused:
    the same weights under another nonlinearity are not the source's network.

    Returns how many, and the source's tensors that did not fit (warned on stderr: e.g. a
    configuration with another target space re-initializes the head, which a user who meant to
    fine-tune the whole model must hear). None fitting is an error.
    """
    if None not in (source.activation, activation) and source.activation != activation:
        raise ConfigError(f'init_from {source.path}: its network uses activation '
                          f'{source.activation!r}, this configuration {activation!r}: its weights '
                          'would compute another function (set arch.activation to the source\'s)')
    target = model.state_dict()
    prefix = 'arm.' if any(k.startswith('arm.') for k in target) else ''
    copied = {prefix + k: v for k, v in source.state.items()
              if prefix + k in target and target[prefix + k].shape == v.shape}
    if not copied:
        raise ConfigError(f'init_from {source.path}: none of its {len(source.state)} tensors '
                          "fits this configuration's architecture (train with the same arch as "
                          'the source)')
    skipped = sorted(k for k in source.state if prefix + k not in copied)
    if skipped:
        print(f'edgefbg train: warning: init_from {source.path}: {len(skipped)} of its '
              f'{len(source.state)} tensors do not fit this configuration and start fresh '
              f'({", ".join(skipped[:4])}{", ..." if len(skipped) > 4 else ""}); train with '
              "the source's architecture and target_scaling to fine-tune all of it",
              file=sys.stderr)
    target.update(copied)
    model.load_state_dict(target)
    return len(copied), skipped


def station_head_to_code(source: InitSource, regressor: torch.nn.Module) -> InitSource:
    """``source`` as a start for ``regressor`` when that predicts a shape prior's code.

    A source whose head predicts station curvature (the ``spline`` prior) continued by a
    ``pca``-prior regressor (``integrator.PriorCurvatureDecoder``): its last head layer becomes
    the code head whose output is the least-squares projection of the source's on the prior
    (``code_head``), and the source's decoder geometry gives way to the one fitted with the
    prior on the new training markers (the prior is in its units). Any other pair is returned
    as it is.
    """
    decoder = getattr(regressor, 'decoder', None)
    if not isinstance(decoder, PriorCurvatureDecoder) or 'decoder.prior_basis' in source.state:
        return source
    last = [n for n, m in regressor.head.named_modules() if isinstance(m, torch.nn.Linear)][-1]
    weight, bias = f'head.{last}.weight', f'head.{last}.bias'
    if weight not in source.state or bias not in source.state or source.state[weight].shape[0] % 2:
        return source
    scale = float(source.state.get('decoder.kappa_scale', decoder.kappa_scale))
    params = {f'decoder.{n}' for n, _ in decoder.named_parameters()}
    state = {k: v for k, v in source.state.items()
             if not k.startswith('decoder.') or k in params}
    state[weight], state[bias] = decoder.code_head(source.state[weight], source.state[bias],
                                                   scale)
    return dataclasses.replace(source, state=state)


def recover_folded(regressor: torch.nn.Module, names: list[str], source: InitSource,
                   spectra: np.ndarray, inverse: torch.nn.Module) -> float:
    """Fit ``regressor``'s parameters ``names`` so that it reproduces the exported graph.

    ``spectra [N, 3, 125]`` raw counts go through the exported model (onnxruntime) and, scaled
    with the source's own input scaling (whatever the new run's), through
    ``inverse(regressor(.))``; the named parameters are fitted by L-BFGS on the squared
    difference in mm, all others fixed.
    Returns the largest remaining difference (mm).
    """
    want = torch.as_tensor(ShapeModel(source.path).predict(spectra), dtype=torch.float32)
    if source.scaling is None:
        raise ModelContractError(f'{source.path}: no input scaling in the graph to recover with')
    scaled = torch.as_tensor(source.scaling.transform(spectra))
    params = dict(regressor.named_parameters())
    free = [params[n] for n in names]
    was_training = regressor.training
    regressor.eval()
    model, inputs = regressor, scaled
    decoder = getattr(regressor, 'decoder', None)
    if decoder is not None and all(n.startswith('decoder.') for n in names):
        with torch.no_grad():                    # the network before the decoder is fixed
            model, inputs = decoder, regressor.head(regressor.features(scaled))
    frozen = [(p, p.requires_grad) for p in regressor.parameters()]
    for p, _ in frozen:
        p.requires_grad_(False)
    for p in free:
        p.requires_grad_(True)
    opt = torch.optim.LBFGS(free, lr=1.0, max_iter=200, tolerance_grad=1e-12,
                            tolerance_change=1e-14, line_search_fn='strong_wolfe')

    def closure():
        opt.zero_grad()
        loss = ((1e3 * (inverse(model(inputs)) - want)) ** 2).mean()
        loss.backward()
        return loss

    for _ in range(3):
        opt.step(closure)
    with torch.no_grad():
        worst = float((1e3 * (inverse(model(inputs)) - want)).abs().max())
    for p, flag in frozen:
        p.requires_grad_(flag)
    regressor.train(was_training)
    if worst > RECOVERY_TOLERANCE_MM:
        print(f'edgefbg train: warning: init_from {source.path}: {", ".join(names)} are not in '
              f'the graph as named tensors; recovered from its output to within {worst:.3g} '
              f'mm only', file=sys.stderr)
    return worst


def describe(source: InitSource, adopted: bool, copied: int, skipped: list[str],
             recovered: list[str], residual_mm: float | None) -> dict:
    """``info['init_from']`` of a run (what ``edgefbg.trained_on`` cites).

    ``adopted``: the run uses the source's input scaling; ``recovered``: the regressor's
    parameters the source lacks, fitted by `recover_folded` when ``residual_mm`` is given, else
    started fresh.
    """
    out = {'run': str(source.path), 'sha256': source.digest(), 'tensors': copied,
           'not_fitting': skipped,
           'input_scaling': 'source' if adopted else 'refitted'}
    if recovered and residual_mm is None:
        out['fresh'] = recovered
    elif recovered:
        out['recovered'] = recovered
        out['recovered_max_mm'] = residual_mm
    return out
