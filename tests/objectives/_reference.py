"""Plain-PyTorch pieces the loss tests compute their references with."""

from __future__ import annotations

import torch

__all__ = ["mlp"]


def mlp(x, layers):
    """A ReLU MLP on ``x`` from its ``[(weight, bias), ...]`` layers (no ReLU after the last)."""
    for i, (w, b) in enumerate(layers):
        x = x @ w.T + b
        if i < len(layers) - 1:
            x = torch.relu(x)
    return x
