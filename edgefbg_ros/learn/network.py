"""The configurable CNN of the paper's Fig. 3 and the torch twins of the scalers.

``ShapeRegressor(arch, decoder=None)``: Conv1D blocks (Conv -> Sigmoid -> BatchNorm
[-> MaxPool]) over the three spectra as channels, flatten, dropout, optional Dense(head_hidden)
+ Sigmoid (the Siamese arm of Fig. 5), and a linear layer to the 63 scaled target values
(``arch.activation`` may replace every Sigmoid); with a ``decoder``
(``integrator.CurvatureDecoder``) the linear layer predicts its curvature inputs and the
decoder integrates them into the 63 values, for any architecture.

``ShapeNet`` chains ``InputScaler`` -> regressor -> ``TargetInverse``: raw counts in,
absolute points in metres out — the graph that is exported to ONNX (docs/design.md §4).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from edgefbg_ros.contract import POINTS
from edgefbg_ros.learn.scaling import InputScaling, TargetScaling
from edgefbg_ros.learn.train_config import ArchSpec
from edgefbg_ros.runtime.normalization import FRAME_FLOOR

_ACTIVATIONS = {'sigmoid': nn.Sigmoid, 'relu': nn.ReLU, 'silu': nn.SiLU}


def activation(arch: ArchSpec) -> nn.Module:
    """A fresh module of ``arch.activation``."""
    return _ACTIVATIONS[arch.activation]()


class ConvFeatures(nn.Module):
    """The feature extractor: the conv blocks of ``arch``, flattened."""

    def __init__(self, arch: ArchSpec):
        super().__init__()
        arch.validate()
        layers: list[nn.Module] = []
        channels = arch.in_channels
        for spec in arch.conv:
            padding = arch.conv_padding
            if padding == 'same' and spec.kernel % 2 == 0:
                # what torch's padding='same' does with an extra copy (and a warning), and what
                # Keras does: the odd extra zero goes to the right
                layers.append(nn.ConstantPad1d(((spec.kernel - 1) // 2, spec.kernel // 2), 0.0))
                padding = 0
            layers += [nn.Conv1d(channels, spec.channels, spec.kernel, padding=padding),
                       activation(arch), nn.BatchNorm1d(spec.channels)]
            if spec.pool > 1:
                layers.append(nn.MaxPool1d(spec.pool, ceil_mode=arch.pool_padding == 'same'))
            channels = spec.channels
        self.blocks = nn.Sequential(*layers)
        self.dim = arch.feature_dim()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, 3, 125]`` scaled spectra -> ``[N, feature_dim]``."""
        return self.blocks(x).flatten(1)


class ShapeRegressor(nn.Module):
    """Feature extractor + regression head [+ decoder] -> ``[N, 63]`` scaled targets."""

    def __init__(self, arch: ArchSpec, decoder: nn.Module | None = None):
        super().__init__()
        self.features = ConvFeatures(arch)
        head: list[nn.Module] = [nn.Dropout(arch.dropout)] if arch.dropout > 0 else []
        width = self.features.dim
        if arch.head_hidden:
            head += [nn.Linear(width, arch.head_hidden), activation(arch)]
            width = arch.head_hidden
        head.append(nn.Linear(width, decoder.inputs if decoder is not None else arch.outputs))
        self.head = nn.Sequential(*head)
        self.decoder = decoder

    def output(self, features: torch.Tensor) -> torch.Tensor:
        """Flattened features -> ``[N, 63]`` scaled targets (head, then the decoder if any)."""
        y = self.head(features)
        return y if self.decoder is None else self.decoder(y)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, 3, 125]`` scaled spectra -> ``[N, 63]``."""
        return self.output(self.features(x))


class InputScaler(nn.Module):
    """Torch twin of ``InputScaling``: ``z = (n(x) - μ) W^T`` over the bin axis.

    With ``normalization='frame'`` the buffer ``frame_reference`` (``scale_in.frame_reference``
    in the exported graph, docs/design.md §4) is the training spectra's mean count ``r`` and
    ``n(x) = x r / max(mean_b x, FRAME_FLOOR r)`` (``runtime.normalization``).
    """

    def __init__(self, scaling: InputScaling):
        super().__init__()
        self.register_buffer('mean', torch.as_tensor(scaling.mean, dtype=torch.float32))
        self.register_buffer('matrix_t', torch.as_tensor(scaling.matrix.T.copy(),
                                                         dtype=torch.float32))
        self.frame = scaling.normalization == 'frame'
        if self.frame:
            self.register_buffer('frame_reference', torch.tensor(
                [scaling.frame_reference], dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, 3, 125]`` raw counts -> scaled spectra."""
        if self.frame:
            r = self.frame_reference
            x = x * (r / torch.maximum(x.mean(dim=-1, keepdim=True), r * FRAME_FLOOR))
        return (x - self.mean) @ self.matrix_t


class TargetInverse(nn.Module):
    """Torch twin of ``TargetScaling.inverse``: per-marker affine map, cumsum for M4."""

    def __init__(self, scaling: TargetScaling):
        super().__init__()
        self.register_buffer('matrix', torch.as_tensor(scaling.matrix, dtype=torch.float32))
        self.register_buffer('offset', torch.as_tensor(scaling.offset, dtype=torch.float32))
        self.cumulative = scaling.cumulative

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """``[N, 63]`` scaled targets -> ``[N, 21, 3]`` points in metres."""
        y = y.reshape(-1, POINTS, 3)
        p = (self.matrix @ y.unsqueeze(-1)).squeeze(-1) + self.offset
        return torch.cumsum(p, dim=1) if self.cumulative else p


class ShapeNet(nn.Module):
    """Raw spectra ``[N, 3, 125]`` counts -> points ``[N, 21, 3]`` m (the exported graph)."""

    def __init__(self, regressor: ShapeRegressor, input_scaling: InputScaling,
                 target_scaling: TargetScaling):
        super().__init__()
        self.scale_in = InputScaler(input_scaling)
        self.regressor = regressor
        self.unscale_out = TargetInverse(target_scaling)

    def forward(self, spectra: torch.Tensor) -> torch.Tensor:
        """Predict absolute marker positions in metres."""
        return self.unscale_out(self.regressor(self.scale_in(spectra)))


def count_parameters(module: nn.Module) -> int:
    """Trainable parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def predict_points(model: ShapeNet, spectra: np.ndarray, batch: int = 1024,
                   device: str = 'cpu') -> np.ndarray:
    """Run ``model`` (eval mode) over ``spectra`` in batches; float32 ``[N, 21, 3]`` m."""
    model.eval()
    out = []
    with torch.inference_mode():
        for k in range(0, len(spectra), batch):
            x = torch.as_tensor(np.asarray(spectra[k:k + batch], np.float32), device=device)
            out.append(model(x).float().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, POINTS, 3), np.float32)
