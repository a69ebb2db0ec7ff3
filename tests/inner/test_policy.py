"""The actor's log-probabilities and entropies against torch.distributions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from morse.inner.policy import Actor


def test_gaussian_log_prob_and_entropy_match_torch_normal() -> None:
    torch.manual_seed(0)
    actor = Actor(5, gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32), log_std_init=-0.3)
    with torch.no_grad():
        actor.log_std.copy_(torch.tensor([-0.5, 0.1, 0.7]))
    obs, actions = torch.randn(7, 5), torch.randn(7, 3)
    logp, entropy = actor.log_prob_entropy(obs, actions)
    ref = actor.dist(obs)
    torch.testing.assert_close(logp, ref.log_prob(actions).sum(-1))
    torch.testing.assert_close(entropy, ref.entropy().sum(-1))
    torch.testing.assert_close(actor(obs, actions), logp)
    # The gradient reaches the network and the log-std, as through the distribution.
    g = torch.autograd.grad(logp.sum() + entropy.sum(), [actor.log_std, actor.net[0].weight])
    g_ref = torch.autograd.grad(
        ref.log_prob(actions).sum() + ref.entropy().sum(), [actor.log_std, actor.net[0].weight]
    )
    for a, b in zip(g, g_ref, strict=True):
        torch.testing.assert_close(a, b)


def test_categorical_log_prob_and_entropy_match_torch_categorical() -> None:
    torch.manual_seed(1)
    actor = Actor(4, gym.spaces.Discrete(3))
    obs, actions = torch.randn(6, 4), torch.randint(0, 3, (6,))
    logp, entropy = actor.log_prob_entropy(obs, actions)
    ref = actor.dist(obs)
    torch.testing.assert_close(logp, ref.log_prob(actions))
    torch.testing.assert_close(entropy, ref.entropy())


def test_mode_is_the_mean_or_the_most_probable_action_and_draws_no_random_numbers() -> None:
    torch.manual_seed(2)
    box = Actor(4, gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32))
    cat = Actor(4, gym.spaces.Discrete(3))
    obs = torch.randn(5, 4)
    state = torch.get_rng_state()
    torch.testing.assert_close(box.mode(obs), box.dist(obs).mean)
    assert torch.equal(cat.mode(obs), cat.dist(obs).probs.argmax(-1))
    assert torch.equal(torch.get_rng_state(), state)  # evaluation leaves the training's action stream alone
    assert box.mode(obs).shape == (5, 2) and cat.mode(obs).shape == (5,)
