"""Reward weights: w(s) = clip(c + delta_psi(s)), fresh delta is zero, c stays in the box."""

from __future__ import annotations

import numpy as np
import torch

from morse.weights import RewardWeights


def test_fresh_state_dependent_weights_equal_constant():
    w = RewardWeights(np.array([0.2, 0.5, 0.9]), (0.0, 1.0), obs_dim=4, state_dependent=True)
    out = w(torch.randn(7, 5, 4))
    assert out.shape == (7, 5, 3)
    torch.testing.assert_close(out, torch.tensor([0.2, 0.5, 0.9]).expand(7, 5, 3))


def test_clipping_and_projection_and_jump():
    w = RewardWeights(np.array([0.5, 0.5]), (-1.0, 1.0), obs_dim=2, state_dependent=True)
    with torch.no_grad():
        w.coef.copy_(torch.tensor([3.0, -3.0]))
        w.delta[-1].bias.fill_(0.3)
    assert w(torch.zeros(1, 2)).abs().max() <= 1.0
    w.project()
    np.testing.assert_allclose(w.constant(), [1.0, -1.0])
    w.set_constant(np.array([0.1, 0.2]))
    torch.testing.assert_close(w(torch.randn(3, 2)), torch.tensor([0.1, 0.2]).expand(3, 2))


def test_weights_are_differentiable_in_coef_and_network():
    w = RewardWeights(np.array([0.5, 0.5]), (0.0, 1.0), obs_dim=2, state_dependent=True)
    (w(torch.randn(4, 2)) * torch.tensor([1.0, -1.0])).sum().backward()
    assert w.coef.grad is not None and w.delta[-1].weight.grad is not None


def test_the_relative_correction_scales_each_weight_by_a_state_dependent_factor():
    c = np.array([0.3, -0.005, 0.0])
    w = RewardWeights(c, (-1.0, 1.0), obs_dim=2, state_dependent=True, relative=True)
    x = 3.0 * torch.randn(6, 2)
    torch.testing.assert_close(w(x), torch.as_tensor(c, dtype=torch.float32).expand(6, 3))  # fresh: c
    with torch.no_grad():
        w.delta[-1].weight.fill_(0.01)
        w.delta[-1].bias.copy_(torch.tensor([0.1, 0.1, 0.1]))
    out = w(x)
    factor = out[:, :2] / torch.as_tensor(c[:2], dtype=torch.float32)
    torch.testing.assert_close(factor[:, 0], factor[:, 1])  # the same fraction of the small weight
    assert (factor > 0).all() and factor.std() > 0.01  # sign kept, and it varies with the state
    assert (out[:, 2] == 0).all()  # a weight at 0 stays 0
    additive = RewardWeights(c, (-1.0, 1.0), obs_dim=2, state_dependent=True)
    additive.load_state_dict(w.state_dict())
    assert (additive(x)[:, 1] > 0).any()  # the additive correction flips the small weight's sign
