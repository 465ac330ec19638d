"""Weight initialisation of the MLPs (orthogonal, as in the reference TCE setup)."""

from __future__ import annotations

import math

from torch import nn

HIDDEN_GAIN = math.sqrt(2.0)


def orthogonal_init_(module: nn.Module, output_gain: float, hidden_gain: float = HIDDEN_GAIN) -> None:
    """Orthogonal weights and zero biases for every ``nn.Linear`` of ``module``, in order; the
    last one gets ``output_gain``, the others ``hidden_gain``.

    Example:
        >>> import torch
        >>> from torchrl.modules import MLP
        >>> mlp = MLP(in_features=4, out_features=1, num_cells=[8, 8])
        >>> orthogonal_init_(mlp, output_gain=1.0)
        >>> w = mlp[0].weight  # [8, 4]: orthogonal columns of norm sqrt(2)
        >>> bool(((w.T @ w) - 2.0 * torch.eye(4)).abs().max() < 1e-5)
        True
    """
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise ValueError("orthogonal_init_: the module has no nn.Linear layer")
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, gain=output_gain if i == len(linears) - 1 else hidden_gain)
        if layer.bias is not None:
            nn.init.zeros_(layer.bias)
