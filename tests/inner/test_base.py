"""The learners' pure objectives: the shaped GAE, the normalised advantage, the mean KL."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

from morse.inner.base import mean_kl, normalize, shaped_gae
from morse.inner.policy import Actor
from morse.inner.storage import RolloutBatch, gae

GAMMA, LAM = 0.9, 0.8


def _batch(t_len: int = 6, n: int = 2, k: int = 3, seed: int = 0) -> RolloutBatch:
    g = torch.Generator().manual_seed(seed)
    dones = torch.zeros(t_len, n)
    dones[2, 0] = 1.0  # env 0: an episode ends at step 2, another is cut by the rollout
    dones[4, 1] = 1.0
    b = RolloutBatch(
        obs=torch.randn(t_len, n, 4, generator=g),
        actions=torch.zeros(t_len, n, dtype=torch.long),
        logp=torch.zeros(t_len, n),
        rewards=torch.randn(t_len, n, k, generator=g),
        dones=dones,
        last_obs=torch.randn(n, 4, generator=g),
    )
    b.values = torch.randn(t_len, n, k, generator=g)
    b.last_values = torch.randn(n, k, generator=g)
    return b


def _hand_gae(b: RolloutBatch, w: torch.Tensor) -> torch.Tensor:
    """Scalar loops: delta_t = w_t.R_t + gamma (1 - d_t) w_{t+1}.V_{t+1} - w_t.V_t, then GAE."""
    t_len, n = b.dones.shape
    out = torch.zeros(t_len, n, dtype=torch.float64)
    for i in range(n):
        acc = 0.0
        for t in reversed(range(t_len)):
            v_next = b.last_values[i] if t == t_len - 1 else b.values[t + 1, i]
            nonterm = 1.0 - float(b.dones[t, i])
            delta = (
                float(w[t, i] @ b.rewards[t, i])
                + GAMMA * nonterm * float(w[t + 1, i] @ v_next)
                - float(w[t, i] @ b.values[t, i])
            )
            acc = delta + GAMMA * LAM * nonterm * acc
            out[t, i] = acc
    return out


def test_shaped_gae_matches_a_hand_computation_with_state_dependent_weights():
    b = _batch()
    w = torch.rand(7, 2, 3, generator=torch.Generator().manual_seed(1))
    got = shaped_gae(b, w, GAMMA, LAM)
    torch.testing.assert_close(got.double(), _hand_gae(b, w), rtol=1e-5, atol=1e-5)


def test_shaped_gae_with_constant_weights_is_the_mix_of_per_component_gaes():
    b = _batch()
    c = torch.tensor([0.5, -1.0, 2.0])
    adv, _ = gae(b.rewards, b.values, b.dones, b.last_values, GAMMA, LAM)
    torch.testing.assert_close(shaped_gae(b, c.expand(7, 2, 3), GAMMA, LAM), (adv * c).sum(-1))


def test_shaped_gae_is_linear_in_the_weights_and_refuses_a_wrong_shape():
    b = _batch()
    g = torch.Generator().manual_seed(2)
    w1, w2 = torch.rand(7, 2, 3, generator=g), torch.rand(7, 2, 3, generator=g)
    torch.testing.assert_close(
        shaped_gae(b, 2 * w1 - w2, GAMMA, LAM),
        2 * shaped_gae(b, w1, GAMMA, LAM) - shaped_gae(b, w2, GAMMA, LAM),
        rtol=1e-5,
        atol=1e-5,
    )
    with pytest.raises(ValueError, match=r"T \+ 1"):
        shaped_gae(b, w1[:-1], GAMMA, LAM)


def test_normalize_is_differentiable_and_standardises():
    x = torch.tensor([1.0, 2.0, 4.0], requires_grad=True)
    y = normalize(x)
    assert float(y.detach().mean()) == pytest.approx(0.0, abs=1e-6)
    assert float(y.detach().std()) == pytest.approx(1.0, abs=1e-6)
    (g,) = torch.autograd.grad(y[0], x)
    assert float(g.abs().sum()) > 0
    # Scale invariance: the normalised advantage does not see the overall scale of the weights.
    torch.testing.assert_close(normalize(3 * x), y)


def test_mean_kl_of_a_categorical_policy_is_zero_with_zero_gradient_and_psd_hessian():
    torch.manual_seed(0)
    actor = Actor(3, gym.spaces.Discrete(4), hidden=(8,))
    obs = torch.randn(20, 3)
    params = dict(actor.named_parameters())
    kl = mean_kl(actor, params, obs)
    grads = torch.autograd.grad(kl, list(params.values()), create_graph=True)
    assert float(kl.detach()) == pytest.approx(0.0, abs=1e-7)
    assert all(float(g.detach().abs().max()) < 1e-6 for g in grads)
    # F v . v >= 0 for random v (Fisher information is positive semi-definite).
    for _ in range(5):
        v = [torch.randn_like(p) for p in params.values()]
        fv = torch.autograd.grad(grads, list(params.values()), grad_outputs=v, retain_graph=True)
        assert sum(float((a * b).sum()) for a, b in zip(fv, v, strict=True)) >= -1e-6
