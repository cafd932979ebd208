"""The ReLU MLP every net is built from, and numpy <-> state-dict helpers for weight broadcast."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn


class Float32Linear(nn.Linear):
    """nn.Linear that computes in float32 even under autocast: the nets' output layers, whose values
    (Q near -300, log std, rewards) bf16 would round to 3 significant digits."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):  # and the input in the weights' dtype
            return super().forward(x.to(self.weight.dtype))


def make_mlp(in_dim: int, hidden_sizes: Sequence[int], out_dim: int) -> nn.Sequential:
    """Linear layers with ReLU between them and no activation on the output (a `Float32Linear`).

    Args:
        in_dim: input features.
        hidden_sizes: widths of the hidden layers; empty gives a single linear layer.
        out_dim: output features.

    Returns:
        A module mapping (B, in_dim) float32 to (B, out_dim) float32.
    """
    layers: list[nn.Module] = []
    width = in_dim
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers.append(Float32Linear(width, out_dim))
    return nn.Sequential(*layers)


def numpy_state_dict(module: nn.Module) -> dict[str, np.ndarray]:
    """Numpy copies of a module's state dict (parameters and buffers), e.g. to broadcast weights.

    Args:
        module: any torch module, on any device.

    Returns:
        name -> array copy; later training does not change the arrays.
    """
    return {name: value.detach().cpu().numpy().copy() for name, value in module.state_dict().items()}


def load_numpy_state_dict(module: nn.Module, state: Mapping[str, np.ndarray]) -> None:
    """Copy arrays from `numpy_state_dict` into `module` in place (strict: names must match).

    Args:
        module: the module to overwrite.
        state: name -> array, as returned by `numpy_state_dict`.
    """
    # torch.from_numpy refuses read-only arrays (what Ray's object store hands out): copy first.
    module.load_state_dict({name: torch.as_tensor(np.array(value)) for name, value in state.items()})
