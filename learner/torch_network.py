"""The Q-network as a torch module: for exports and as the oracle of tests/test_dqn.py. Training
never imports this (learner/dqn.py holds the network in numpy)."""

from __future__ import annotations

import torch
import torch.nn as nn

from auv_sil.mlp import Params


class QNetwork(nn.Module):
    """The MLP as a torch module (its init is what learner.dqn.initial_params draws in numpy)."""

    def __init__(self, state_dim: int, n_actions: int, hidden_sizes: tuple[int, ...] = (64, 64)):
        super().__init__()
        layers: list[nn.Module] = []
        width = state_dim
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, n_actions))
        self.network = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.network(x)


def params_of(module: QNetwork) -> Params:
    """A torch QNetwork's weights as numpy Params (copied)."""
    linears = [m for m in module.network if isinstance(m, nn.Linear)]
    return [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in linears]


def module_of(params: Params) -> QNetwork:
    """Numpy Params as a torch QNetwork (copied)."""
    sizes = [W.shape for W, _ in params]
    module = QNetwork(sizes[0][0], sizes[-1][1], tuple(out for _, out in sizes[:-1]))
    linears = [m for m in module.network if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for m, (W, b) in zip(linears, params):
            m.weight.copy_(torch.from_numpy(W.T))
            m.bias.copy_(torch.from_numpy(b))
    return module
