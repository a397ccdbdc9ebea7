"""The Siamese network of §2.4 / Fig. 5.

Two arms share one ``ShapeRegressor`` (the feature extractor and its regression head, Dense
(1344) + Sigmoid -> Dense(63), or a curvature decoder after it). The similarity arm takes the
Euclidean distance between the two feature vectors -> BatchNorm -> Dense(1) -> Sigmoid: near
0 for close feature vectors (genuine pairs), near 1 for distant ones (imposters). Only one
regression arm is exported. The arm may be a model of the recent past
(``temporal.TemporalRegressor``): the pairs then compare the per-frame encoder's features, and
``tasks.SiameseSequenceTask`` runs the arm's filter over each anchor's chunk.
"""

from __future__ import annotations

import torch
from torch import nn

from .network import ShapeRegressor
from .train_config import ArchSpec


class SiameseNet(nn.Module):
    """``(x_a, x_b) -> (y_a, y_b, similarity)`` with shared weights."""

    def __init__(self, arch: ArchSpec, decoder: nn.Module | None = None,
                 arm: ShapeRegressor | None = None):
        super().__init__()
        self.arm = arm if arm is not None else ShapeRegressor(arch, decoder)
        self.similarity = nn.Sequential(nn.BatchNorm1d(1), nn.Linear(1, 1), nn.Sigmoid())

    def forward(self, x_a: torch.Tensor, x_b: torch.Tensor, partner_grad: bool = True):
        """Both arms in one batched pass (one BatchNorm statistic over both inputs' batch).

        With ``partner_grad=False`` the partner runs in a pass of its own without autograd
        (``SiameseConfig.partner_grad``): its features are a constant of the step.
        """
        if partner_grad:
            n = len(x_a)
            features = self.arm.features(torch.cat([x_a, x_b]))
            y = self.arm.output(features)
            f_a, f_b, y_a, y_b = features[:n], features[n:], y[:n], y[n:]
        else:
            with torch.no_grad():
                f_b = self.arm.features(x_b)
                y_b = self.arm.output(f_b)
            f_a = self.arm.features(x_a)
            y_a = self.arm.output(f_a)
        distance = torch.linalg.vector_norm(f_a - f_b, dim=1, keepdim=True)
        return y_a, y_b, self.similarity(distance).squeeze(1)
