"""A model of the recent past: the per-frame CNN, a causal filter over its features, the head.

The 3-spectra network sees 30 ms of the fiber; the shape moves slowly against the read-out
noise, so the frames before carry information it throws away (docs/design.md §4, "A model of
the recent past"). :class:`TemporalRegressor` keeps the per-frame network of
:class:`~edgefbg_ros.learn.network.ShapeRegressor` (its ``features``, ``head`` and ``decoder``
keep their names, so ``init_from`` copies a 3-spectra model into it) and puts a causal
depthwise filter over the last ``frames`` feature vectors between the two
(:class:`CausalFeatureFilter`). The filter starts as the identity (only the current frame's
tap is 1), so a run started from a 3-spectra model starts at that model's predictions.

A missing past (the start of a recording, a reset after a gap) is not zeros in the features:
each missing frame is replaced by the current one, as if the fiber had been still. The
exported file keeps the past in a recurrent state (docs/design.md §4: ``state_past`` ->
``state_past_out``, ``[N, frames - 1, D + 1]``, each row a past frame's features times its
validity and the validity), which the node starts from zeros, so "no past" in the state is
exactly "replace by the current frame" here: training on chunks of recordings (their first
frames without a past) and the node after a reset compute the same function.

Training runs the filter over whole chunks ``[B, L, 3, 125]`` (the CNN once per frame);
:meth:`TemporalRegressor.step` is the same function one frame at a time with the state, what
:class:`TemporalStepNet` exports.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .network import ShapeRegressor


class CausalFeatureFilter(nn.Module):
    """``g_t = sum_j w_j x_{t-K+j}`` per feature over the last ``frames`` = K + 1 frames.

    A frame before the start of the chunk (or of the state's past) counts as the current one.
    ``weight [D, frames]``: tap ``frames - 1`` is the current frame (1 at the start), the others
    are the past, oldest first (0 at the start).
    """

    def __init__(self, dim: int, frames: int):
        super().__init__()
        if frames < 1:
            raise ValueError(f'frames must be >= 1, got {frames}')
        w = torch.zeros(dim, frames)
        w[:, -1] = 1.0
        self.weight = nn.Parameter(w)
        self.dim, self.frames = dim, frames

    @property
    def past(self) -> int:
        """Past frames the filter reads (K)."""
        return self.frames - 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, L, D]`` features of consecutive frames -> ``[B, L, D]`` filtered."""
        k = self.past
        if k == 0:
            return x * self.weight[:, 0]
        b, length, d = x.shape
        xt = x.transpose(1, 2)                                          # [B, D, L]
        w = self.weight.unsqueeze(1)                                    # [D, 1, K+1]
        seen = F.conv1d(F.pad(xt, (k, 0)), w, groups=d)                 # the taps with a frame
        missing = torch.cat([x.new_ones(1, d, k), x.new_zeros(1, d, length)], dim=2)
        share = F.conv1d(missing, w, groups=d)                          # [1, D, L]
        return (seen + xt * share).transpose(1, 2)

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame: ``x [N, D]``, ``state [N, K, D + 1]`` -> (``[N, D]``, the next state)."""
        k = self.past
        past_w = self.weight[:, :k]                                     # [D, K]
        values, valid = state[..., :-1], state[..., -1]                 # [N, K, D], [N, K]
        seen = (values * past_w.t().unsqueeze(0)).sum(dim=1)            # [N, D]
        share = self.weight[:, k] + (1.0 - valid) @ past_w.t()          # [N, D]
        row = torch.cat([x, torch.ones_like(x[:, :1])], dim=1).unsqueeze(1)
        return seen + x * share, torch.cat([state[:, 1:], row], dim=1)


class TemporalRegressor(ShapeRegressor):
    """``ShapeRegressor`` with a :class:`CausalFeatureFilter` between features and head.

    Input ``[B, L, 3, 125]`` chunks of consecutive frames (or ``[N, 3, 125]``, each sample
    without a past).
    """

    def __init__(self, arch, frames: int, decoder: nn.Module | None = None,
                 reset_after_ms: float = 50.0):
        super().__init__(arch, decoder)
        self.temporal = CausalFeatureFilter(self.features.dim, frames)
        self.reset_after_ms = float(reset_after_ms)
        """A stamp step longer than this starts the past again (``runtime.runs``)."""

    @property
    def state_shape(self) -> tuple[int, int]:
        """``(K, D + 1)``: the exported state's shape after the batch."""
        return self.temporal.past, self.features.dim + 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, L, 3, 125]`` -> ``[B, L, outputs]``; ``[N, 3, 125]`` -> ``[N, outputs]``."""
        alone = x.dim() == 3
        if alone:
            x = x.unsqueeze(1)
        b, length = x.shape[:2]
        f = self.features(x.flatten(0, 1)).view(b, length, -1)
        y = self.output(self.temporal(f).flatten(0, 1)).view(b, length, -1)
        return y[:, 0] if alone else y

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame per sample: ``[N, 3, 125]`` and its state -> (``[N, outputs]``, state)."""
        g, state = self.temporal.step(self.features(x), state)
        return self.output(g), state

    def zero_state(self, n: int, device=None) -> torch.Tensor:
        """The state of ``n`` streams without a past (docs/design.md §4: zeros)."""
        return torch.zeros(n, *self.state_shape, device=device)


def regressor_of(config, decoder: nn.Module | None = None) -> ShapeRegressor:
    """The regressor ``config`` trains.

    A :class:`TemporalRegressor` where ``config.temporal`` reads a past, else the 3-spectra
    ``ShapeRegressor``.
    """
    t = config.temporal
    if t.enabled:
        return TemporalRegressor(config.arch, t.frames, decoder, t.reset_after_ms)
    return ShapeRegressor(config.arch, decoder)


class TemporalStepNet(nn.Module):
    """The exported graph of a :class:`TemporalRegressor` inside ``ShapeNet``'s scalers.

    ``(spectra [N, 3, 125] counts, state_past)`` -> ``(points [N, 21, 3] m, state_past_out)``.
    """

    def __init__(self, net: nn.Module):
        super().__init__()
        self.scale_in, self.regressor, self.unscale_out = (net.scale_in, net.regressor,
                                                           net.unscale_out)

    def forward(self, spectra: torch.Tensor, state_past: torch.Tensor):
        """One frame per stream (docs/design.md §4)."""
        y, state = self.regressor.step(self.scale_in(spectra), state_past)
        return self.unscale_out(y), state
