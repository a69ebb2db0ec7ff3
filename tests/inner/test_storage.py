"""Per-component returns and GAE against hand-computed values."""

from __future__ import annotations

import numpy as np
import torch

from morse.inner.normalize import RunningNorm
from morse.inner.storage import discounted_returns, gae


def test_discounted_returns_per_component_with_episode_end_and_bootstrap():
    # T=3, N=1, K=2. Episode ends at t=1; t=2 starts a new one, cut by the rollout -> bootstrap 10.
    r = torch.tensor([[[1.0, 0.0]], [[2.0, 1.0]], [[3.0, 0.0]]])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    last_v = torch.tensor([[10.0, 20.0]])
    g = discounted_returns(r, d, last_v, gamma=0.5)
    expected = torch.tensor([[[1 + 0.5 * 2, 0 + 0.5 * 1]], [[2.0, 1.0]], [[3 + 0.5 * 10, 0 + 0.5 * 20]]])
    torch.testing.assert_close(g, expected)


def test_gae_lambda_one_equals_returns_minus_values_and_lambda_zero_is_td():
    gen = torch.Generator().manual_seed(0)
    r = torch.randn(5, 2, 3, generator=gen)
    v = torch.randn(5, 2, 3, generator=gen)
    d = torch.zeros(5, 2)
    d[2, 0] = 1.0
    lv = torch.randn(2, 3, generator=gen)
    adv1, ret1 = gae(r, v, d, lv, gamma=0.9, lam=1.0)
    torch.testing.assert_close(ret1, discounted_returns(r, d, lv, 0.9))
    torch.testing.assert_close(adv1, ret1 - v)
    adv0, _ = gae(r, v, d, lv, gamma=0.9, lam=0.0)
    next_v = torch.cat([v[1:], lv[None]], 0)
    td = r + 0.9 * (1 - d).unsqueeze(-1) * next_v - v
    torch.testing.assert_close(adv0, td)


def test_running_norm_matches_batch_statistics():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(4000, 2))
    norm = RunningNorm(2)
    for chunk in np.split(x, 8):
        norm.update(chunk)
    np.testing.assert_allclose(norm.mean, x.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var, x.var(0), rtol=1e-3)
    z = norm(x)
    assert abs(z.mean()) < 1e-2 and abs(z.std() - 1) < 1e-2


def test_bootstrap_truncated_adds_discounted_final_values_to_the_heuristic_heads_only():
    from morse.inner.storage import RolloutBatch, bootstrap_truncated

    r = torch.ones(4, 3, 3)
    batch = RolloutBatch(
        obs=torch.zeros(4, 3, 2), actions=torch.zeros(4, 3, 1), logp=torch.zeros(4, 3), rewards=r,
        dones=torch.zeros(4, 3), last_obs=torch.zeros(3, 2),
        truncated_index=torch.tensor([[1, 2], [3, 0]]), truncated_obs=torch.tensor([[1.0, 0.0], [2.0, 0.0]]),
    )  # fmt: skip
    values = lambda o: o[:, :1] * torch.tensor([100.0, 10.0, -1.0])  # noqa: E731  [M, K]
    out = bootstrap_truncated(batch, values, gamma=0.5)
    expected = torch.ones(4, 3, 3)
    expected[1, 2, 1:] += 0.5 * torch.tensor([10.0, -1.0])
    expected[3, 0, 1:] += 0.5 * torch.tensor([20.0, -2.0])
    torch.testing.assert_close(out, expected)
    assert torch.equal(batch.rewards, torch.ones(4, 3, 3))  # the batch's own rewards are not modified
    batch.truncated_index, batch.truncated_obs = torch.zeros(0, 2, dtype=torch.long), torch.zeros(0, 2)
    assert bootstrap_truncated(batch, values, 0.5) is batch.rewards
