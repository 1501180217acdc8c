"""The Q-network's forward pass in numpy: one definition for training (learner/dqn.py), greedy
evaluation, `auv-sil fly` and the Lua script `auv-sil export --lua` generates (checked against
this by tests/test_policy_file.py)."""

from __future__ import annotations

import numpy as np

Params = list[tuple[np.ndarray, np.ndarray]]
"""(W, b) per linear layer, W as (in, out) so that a layer is x @ W + b; float32."""


def forward_keeping_inputs(params: Params, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Q-values and each layer's input (what backward needs): ReLU between layers."""
    inputs = [x]
    for W, b in params[:-1]:
        x = np.maximum(x @ W + b, 0.0)
        inputs.append(x)
    W, b = params[-1]
    return x @ W + b, inputs


def forward(params: Params, x: np.ndarray) -> np.ndarray:
    """Q-values: the MLP's forward pass (ReLU between layers)."""
    return forward_keeping_inputs(params, x)[0]
