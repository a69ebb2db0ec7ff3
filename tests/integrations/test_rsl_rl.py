"""MorsePPO inside rsl-rl's own OnPolicyRunner, on a tiny torch VecEnv with known per-term rewards."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from rsl_rl.runners import OnPolicyRunner
from tests.rsl_rl_point import PointVecEnv, SummedRewardEnv

from morse.integrations.rsl_rl import REWARD_TERMS_KEY, MorsePPO, MorseVecEnv

MORSE = "morse.integrations.rsl_rl:MorsePPO"


def forward_success(ep):
    return ep.term("forward") > 0.3


def train_cfg(class_name: str = MORSE, morse: dict | None = None) -> dict:
    cfg = {
        "num_steps_per_env": 10,
        "save_interval": 100,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32],
            "activation": "elu",
            "obs_normalization": False,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"},
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32],
            "activation": "elu",
            "obs_normalization": False,
        },
        "algorithm": {
            "class_name": class_name,
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "learning_rate": 1e-3,
            "schedule": "adaptive",
            "gamma": 0.99,
            "lam": 0.95,
            "entropy_coef": 0.01,
            "desired_kl": 0.01,
            "max_grad_norm": 1.0,
            "value_loss_coef": 1.0,
            "clip_param": 0.2,
            "use_clipped_value_loss": True,
            "rnd_cfg": None,
            "symmetry_cfg": None,
        },
    }
    if morse is not None:
        cfg["algorithm"]["morse"] = morse
    return cfg


def quiet(fn, *args, **kwargs):
    """rsl-rl prints its models and observation sets; keep the test log readable."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def morse_runner(morse: dict, success=forward_success, seed: int = 0, env=None) -> OnPolicyRunner:
    torch.manual_seed(seed)
    env = env or MorseVecEnv(PointVecEnv(16, seed), success=success)
    return quiet(OnPolicyRunner, env, train_cfg(MORSE, morse), None)


def learn(runner: OnPolicyRunner, iterations: int) -> None:
    quiet(runner.learn, iterations)


def same(a, b) -> bool:
    """Exact equality of nested checkpoint states (tensors, arrays, containers, scalars)."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in module.state_dict().items()}


# ----------------------------------------------------------------------------------- the env wrapper
def test_reward_manager_components_reproduce_the_envs_own_reward_and_judge_success_at_the_end():
    env = MorseVecEnv(
        PointVecEnv(8, 0, weights={"forward": 2.0, "up": -0.5, "idle": 0.0}), success=forward_success
    )
    assert env.reward_term_names == ("task", "forward", "up")  # the weight-0 term is never computed: left out
    assert env.configured_weights() == {"task": 0.0, "forward": 2.0, "up": 0.5}
    c = torch.tensor([0.0, 2.0, 0.5])
    gen = torch.Generator().manual_seed(1)
    forward = torch.zeros(8)  # the episode's displacement forward
    for step in range(10):
        a = torch.randn(8, 2, generator=gen) + 0.3
        _, reward, dones, extras = env.step(a)
        r = extras[REWARD_TERMS_KEY]
        torch.testing.assert_close((c * r).sum(-1), reward)  # the configured magnitudes are the Oracle
        # sign(weight) * value * dt: the displacement forward, minus the displacement up
        torch.testing.assert_close(r[:, 1:], 0.1 * a.clamp(-1, 1) * torch.tensor([1.0, -1.0]))
        forward += 0.1 * a[:, 0].clamp(-1, 1)
        assert bool(dones.all()) == (step == 9)
        if step < 9:
            assert (r[:, 0] == 0).all()
    assert 0 < r[:, 0].sum() < 8  # some succeeded, some not
    assert torch.equal(r[:, 0], (forward > 0.3).float())  # R_task: 1 on the last step of a success


class FlagEnv(PointVecEnv):
    """Reports its own success flag: every episode succeeds."""

    def step(self, actions):
        obs, rewards, dones, extras = super().step(actions)
        extras["success"] = torch.ones(self.num_envs, dtype=torch.bool)
        return obs, rewards, dones, extras


def test_callable_terms_and_the_envs_success_flag():
    env = MorseVecEnv(FlagEnv(4, 0), terms=lambda e, extras: e.last_terms, term_names=["vx", "vy"])
    for step in range(10):
        a = torch.full((4, 2), 0.5)
        *_, extras = env.step(a)
        assert torch.equal(extras[REWARD_TERMS_KEY], torch.tensor([[float(step == 9), 0.5, 0.5]] * 4))
    env = MorseVecEnv(PointVecEnv(4, 0), terms=lambda e, extras: e.last_terms, term_names=["vx", "vy"])
    with pytest.raises(ValueError, match=r"no success criterion.*PointVecEnv.step put extras\['success'\]"):
        env.step(torch.zeros(4, 2))
    env = MorseVecEnv(PointVecEnv(4, 0), terms=lambda e, extras: e.last_terms[:, :1], term_names=["vx", "vy"])
    with pytest.raises(ValueError, match=r"terms returned \(4, 1\), expected \[N, n\] = \[4, 2\]"):
        env.step(torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"terms=callable needs term_names"):
        MorseVecEnv(PointVecEnv(4, 0), terms=lambda e, extras: e.last_terms)


# ----------------------------------------------------------------------------------- (a) faithful plug-in
def test_scalar_critic_at_constant_weights_is_rsl_rl_ppo_on_the_summed_reward():
    c = {"task": 0.5, "forward": 1.0, "up": 0.25}
    ours = morse_runner({"method": "constant", "critic": "scalar", "init_weights": c})
    start = params(ours.alg.actor)
    learn(ours, 3)
    torch.manual_seed(0)
    env = SummedRewardEnv(
        MorseVecEnv(PointVecEnv(16, 0), success=forward_success), torch.tensor(list(c.values()))
    )
    ref = quiet(OnPolicyRunner, env, train_cfg("PPO"), None)
    learn(ref, 3)
    assert type(ref.alg).__name__ == "PPO" and isinstance(ours.alg, MorsePPO)
    assert any(not torch.equal(start[k], v) for k, v in ours.alg.actor.state_dict().items())  # it trained
    for mine, theirs in ((ours.alg.actor, ref.alg.actor), (ours.alg.critic, ref.alg.critic)):
        for (k, a), b in zip(mine.state_dict().items(), theirs.state_dict().values(), strict=True):
            assert torch.equal(a, b), k
    assert ours.alg.learning_rate == ref.alg.learning_rate


# ----------------------------------------------------------------------------------- (b) the K-head critic
def test_k_head_critic_learns_the_point_task():
    runner = morse_runner({"method": "constant", "init_weights": {"forward": 1.0}, "perf_episodes": 16})
    alg = runner.alg
    assert alg.critic.mlp[-1].out_features == 3 and alg.storage.values.shape == (10, 16, 3)
    learn(runner, 1)
    first = alg.outer.perf()
    learn(runner, 24)
    assert first <= 0.3 and alg.outer.perf() >= 0.9  # success of the last 16 episodes
    # each head regresses its own return: the task head's normalised targets are not the forward head's
    assert not torch.allclose(alg.storage.returns[..., 0], alg.storage.returns[..., 1])


# ----------------------------------------------------------------------------------- (c) the outer loop
@pytest.mark.parametrize("critic", ["k-head", "scalar"])
def test_the_weight_step_moves_towards_the_term_that_the_task_rewards(critic):
    names = ("task", "forward", "up")
    moved = {}
    for term in ("forward", "up"):
        runner = morse_runner(
            {
                "method": "gradient",
                "critic": critic,
                "init_weights": {"task": 0.2, "forward": 0.5, "up": 0.5},
                "perf_episodes": 16,
                "lr_coef": 0.05,
                "state_dependent": False,
            },
            success=lambda ep, t=term: ep.term(t) > 0.3,
        )
        learn(runner, 5)
        assert runner.alg.outer.log.weight_updates > 0
        w = dict(zip(names, runner.alg.outer.weights.constant(), strict=True))
        moved[term] = w["forward"] - w["up"]
    assert moved["forward"] > 0.03 and moved["up"] < -0.03  # started equal


@pytest.mark.parametrize("method", ["morse-no-wait", "morse-no-policy-reset"])
def test_a_jump_sets_new_weights_and_resets_the_policy(method):
    runner = morse_runner(
        {"method": method, "explore_every": 2, "perf_episodes": 10, "alpha": 1.0, "inner_patience": 0}
    )
    alg = runner.alg
    resets = []
    reset = alg.reset_policy
    alg.reset_policy = lambda seed: (resets.append(seed), reset(seed))
    learn(runner, 1)
    before_w, before_actor = alg.outer.weights.constant(), params(alg.actor)
    assert alg.actor.distribution.std_param.ne(1.0).any()  # trained away from init_std
    learn(runner, 1)  # iteration 2: the check; P < 1 and improvement < alpha = 1: the trigger jumps
    assert alg.last_stats["event"] == "jump" and alg.outer.log.jumps == 1
    assert not (alg.outer.weights.constant() == before_w).any()
    assert alg.outer.perf() is None  # P forgets the episodes of the old weights
    if method == "morse-no-wait":
        assert len(resets) == 1
        assert torch.equal(alg.actor.distribution.std_param, torch.ones(2))  # back to init_std
        assert alg.optimizer.state_dict()["state"] == {}  # a fresh optimiser
        assert all(
            not torch.equal(before_actor[k], v) for k, v in alg.actor.state_dict().items() if "mlp" in k
        )
    else:
        assert resets == [] and alg.optimizer.state_dict()["state"] != {}


def test_finish_returns_to_the_best_point_weights_and_policy():
    runner = morse_runner({"method": "morse-no-wait", "explore_every": 2, "perf_episodes": 10, "alpha": 1.0})
    learn(runner, 4)
    alg = runner.alg
    assert alg.outer.best_state is not None and alg.outer.log.jumps >= 1
    best = alg.outer.best_state
    alg.outer.recent.clear()
    alg.outer.recent.extend([False] * 10)  # the current point fails: the best one beats it
    assert alg.finish()
    torch.testing.assert_close(alg.outer.weights.state_dict(), best["weights"], rtol=0, atol=0)
    torch.testing.assert_close(alg.actor.state_dict(), best["policy"]["actor"], rtol=0, atol=0)


# ----------------------------------------------------------------------------------- (d) checkpoints
def test_save_and_load_resume_bit_exactly(tmp_path):
    morse = {
        "method": "morse",
        "explore_every": 2,
        "perf_episodes": 10,
        "inner_patience": 1,
        "alpha": 0.5,
        "init_weights": {"task": 0.2, "forward": 0.1, "up": 0.9},
    }
    whole = morse_runner(morse)
    learn(whole, 6)

    first = morse_runner(morse)
    learn(first, 3)
    quiet(first.save, str(tmp_path / "model_3.pt"))
    env_state = first.env.env.state_dict()  # the simulator's own state is the user's to keep
    resumed = morse_runner(morse, seed=123)  # other initial networks and RNG: all must come from the file
    resumed.env.env.load_state_dict(env_state)
    quiet(resumed.load, str(tmp_path / "model_3.pt"))
    learn(resumed, 3)

    a, b = whole.alg, resumed.alg
    # after the save point the outer loop waits, steps the weights, and jumps (RND sampler, seeded reset)
    assert a.outer.log.jumps == 1 and a.outer.log.weight_updates > 0
    for x, y in ((a.actor, b.actor), (a.critic, b.critic), (a.outer.weights, b.outer.weights)):
        torch.testing.assert_close(x.state_dict(), y.state_dict(), rtol=0, atol=0)
    torch.testing.assert_close(a.optimizer.state_dict(), b.optimizer.state_dict(), rtol=0, atol=0)
    assert same(a.outer.state_dict(), b.outer.state_dict())  # explorer, RND, P, windows, best point
    assert a.last_stats == b.last_stats


# ----------------------------------------------------------------------------------- (e) clear errors
def test_an_env_without_reward_components_is_refused_by_name():
    torch.manual_seed(0)
    with pytest.raises(ValueError, match=r"PointVecEnv has no reward_term_names; wrap it in .*MorseVecEnv"):
        quiet(OnPolicyRunner, PointVecEnv(4, 0), train_cfg(MORSE, {}), None)


def test_missing_or_misshaped_components_at_a_step_are_refused():
    alg = morse_runner({"method": "constant"}).alg
    obs = PointVecEnv(16, 0).get_observations()
    with torch.inference_mode():
        alg.act(obs)
        with pytest.raises(ValueError, match=r"no 'reward_terms'.*MorseVecEnv"):
            alg.process_env_step(obs, torch.zeros(16), torch.zeros(16), {})
        with pytest.raises(
            ValueError,
            match=r"shape \(16, 4\), expected \[N, K\] = \[16, 3\] for \['task', 'forward', 'up'\]",
        ):
            alg.process_env_step(
                obs, torch.zeros(16), torch.zeros(16), {REWARD_TERMS_KEY: torch.zeros(16, 4)}
            )


def test_bad_configs_name_the_culprit():
    with pytest.raises(ValueError, match=r"init_weights: unknown components \['speed'\]"):
        morse_runner({"init_weights": {"speed": 0.5}})
    with pytest.raises(ValueError, match=r"init_weights: \{'up': 2.0\} outside the bounds"):
        morse_runner({"init_weights": {"up": 2.0}})
    with pytest.raises(ValueError, match=r"algorithm.morse: unknown keys \['explore_evry'\]"):
        morse_runner({"explore_evry": 5})
    with pytest.raises(ValueError, match=r"curvature_damping must be > 0"):
        morse_runner({"curvature_damping": 0.0})
    with pytest.raises(ValueError, match=r"reward terms \['idle'\] have weight 0"):
        MorseVecEnv(PointVecEnv(4, 0, weights={"forward": 1.0, "idle": 0.0}), term_names=["idle"])
    with pytest.raises(ValueError, match=r"SummedRewardEnv has no Isaac Lab / mjlab reward_manager"):
        MorseVecEnv(SummedRewardEnv(PointVecEnv(4, 0), torch.ones(2)), success=forward_success)
