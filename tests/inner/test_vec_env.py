"""The VecEnv contract: a pure-torch task trains end to end through the trainer, evaluation runs exactly n
fresh episodes on it, resume is exact, and VecEnvs that break the contract are named."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tests.coin import LONG, coin_task
from tests.vec_pointmass import STEPS, VecPointMass, vec_pointmass_task

from morse.inner.gym_vec_env import GymVecEnv
from morse.inner.runner import TaskRunner
from morse.tasks.task import Task, TaskError
from morse.trainer.api import run_training, train
from morse.trainer.config import TrainConfig

KW = dict(total_steps=16 * 40 * 6, n_envs=16, n_steps=40, eval_episodes=40, learner={"batch_size": 128})


def test_a_pure_torch_task_trains_with_constant_weights():
    res = train(vec_pointmass_task(), method="constant", seed=0, init_weights={"forward": 1.0}, **KW)
    assert len(res.history) == 6 and all(
        r["episodes"] == 16 * 2 for r in res.history
    )  # 40 steps, 20-step eps
    first, last = res.history[0]["terms"]["forward"], res.history[-1]["terms"]["forward"]
    assert last > first  # the policy learns to push forward
    assert 0.0 <= res.success_rate <= 1.0 and res.weights["forward"] == 1.0


def test_a_pure_torch_task_trains_with_morse():
    kw = {**KW, "total_steps": 16 * 40 * 8}
    res = train(vec_pointmass_task(), method="morse", seed=1, explore_every=2, **kw)
    assert len(res.history) == 8
    assert any(r["hypergrad_norm"] is not None for r in res.history)  # the outer loop ran on the VecEnv
    assert any(r["event"] in ("jump", "wait", "return") for r in res.history)
    assert set(res.weights) == {"task", "forward", "ctrl"}


def test_evaluation_runs_exactly_n_fresh_episodes_on_a_vec_env():
    runner = TaskRunner(vec_pointmass_task(), 16, seed=0)
    push = lambda o: torch.ones(o.shape[0], 1)  # noqa: E731  x0 in [-0.1, 0.1] + 20 * 0.1 = 2 > GOAL
    eps = runner.evaluation_episodes(push, 40, seed=7)
    assert [(r, i) for r, i, _ in eps] == [(r, i) for r in range(2) for i in range(16)] + [
        (2, i) for i in range(8)
    ]
    assert all(rec.success and rec.length == STEPS for *_, rec in eps)
    assert all(rec.term_sums["forward"] == pytest.approx(2.0) for *_, rec in eps)
    stay = lambda o: torch.zeros(o.shape[0], 1)  # noqa: E731
    assert runner.evaluate(stay, 24, seed=7) == 0.0
    # Reproducible: the same seeds give the same episodes, whatever ran in between.
    x0 = lambda: runner.evaluation_episodes(lambda o: o[:, :1] * 0 + 0.5, 20, seed=3)  # noqa: E731
    assert [r.term_sums for *_, r in x0()] == [r.term_sums for *_, r in x0()]
    runner.close()


def test_resume_is_exact_on_a_vec_env(tmp_path):
    cfg = TrainConfig(task="vec-pointmass", method="morse", algo="ppo", total_steps=16 * 30 * 6, seed=2,
                      n_envs=16, n_steps=30, explore_every=2, checkpoint_every=2, eval_episodes=16,
                      learner={"batch_size": 120})  # fmt: skip
    task = vec_pointmass_task()
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(
        cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=3
    )  # mid-episode (30 % 20)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("epoch_s", "outer_s")} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    assert resumed.weights == full.weights and resumed.success_rate == full.success_rate


def test_vec_task_definitions_are_checked():
    with pytest.raises(TaskError, match=r"task 'v': declare exactly one of make_env .* got both"):
        Task("v", make_env=lambda: None, terms=("a",), make_vec_env=VecPointMass)
    with pytest.raises(TaskError, match=r"task 'v': declare exactly one of make_env .* got neither"):
        Task("v", terms={"a": "a"}, success=lambda ep: True)
    with pytest.raises(TaskError, match=r"the VecEnv judges success .* leave success unset"):
        Task("v", terms=("a",), success=lambda ep: True, make_vec_env=VecPointMass)
    with pytest.raises(TaskError, match=r"terms names the VecEnv's term columns: a sequence of strings"):
        Task("v", terms={"a": "a"}, make_vec_env=VecPointMass)
    with pytest.raises(TaskError, match=r"must be distinct and not 'task'"):
        Task("v", terms=("a", "a"), make_vec_env=VecPointMass)
    assert vec_pointmass_task().with_bounds((-1, 1)).make_vec_env is VecPointMass


def test_a_vec_env_that_does_not_fit_its_task_is_named():
    wrong_names = Task("v", terms=("forward", "effort"), make_vec_env=VecPointMass)
    with pytest.raises(
        TaskError, match=r"task 'v': make_vec_env: term_names \['forward', 'ctrl'\] != the task's"
    ):
        TaskRunner(wrong_names, 4, seed=0)
    wrong_count = Task("v", terms=("forward", "ctrl"), make_vec_env=lambda n, s, d: VecPointMass(n + 1, s, d))
    with pytest.raises(TaskError, match=r"num_envs 5 != 4"):
        TaskRunner(wrong_count, 4, seed=0)
    with pytest.raises(ValueError, match=r"brings its own VecEnv: env_workers / env_backend do not apply"):
        TaskRunner(vec_pointmass_task(), 4, seed=0, env_workers=1)

    class BadShapes(VecPointMass):
        def step(self, actions):
            out = super().step(actions)
            out.terms = out.terms[:, :1]
            return out

    runner = TaskRunner(Task("v", terms=("forward", "ctrl"), make_vec_env=BadShapes), 4, seed=0)
    with pytest.raises(TaskError, match=r"VecEnv.step returned terms \(4, 1\) \(expected \(4, 2\)\)"):
        runner.collect(lambda o: (torch.zeros(4, 1), torch.zeros(4)), 3, 0)


def test_gym_vec_env_reports_final_observations_truncations_and_episode_results():
    """Coin: failures terminate early, successes hit the 40-step limit (final obs 1.0, then reset to 0)."""
    env = GymVecEnv(coin_task(), 8)
    obs = env.reset(list(range(8)))
    assert obs.shape == (8, 1) and obs.dtype == torch.float32
    seen_trunc = seen_term = 0
    for _ in range(3 * LONG):
        step = env.step(torch.zeros(8, 1))
        assert not bool((step.terminated & step.truncated).any())
        if bool(step.truncated.any()):
            seen_trunc += 1
            torch.testing.assert_close(
                step.final_obs[step.truncated], torch.ones(int(step.truncated.sum()), 1)
            )
            assert bool(step.success[step.truncated].all()) and bool(
                (step.length[step.truncated] == LONG).all()
            )
            torch.testing.assert_close(step.obs[step.truncated], torch.zeros(int(step.truncated.sum()), 1))
        seen_term += int(step.terminated.sum())
        assert not bool(step.success[step.terminated].any())
    assert seen_trunc and seen_term
    env.close()


def _numpy_running_norm(batches: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """The running normalisation as it was written in NumPy (before the torch version)."""
    mean, var, count = np.zeros(batches[0].shape[1]), np.ones(batches[0].shape[1]), 1e-4
    for x in batches:
        b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
        delta = b_mean - mean
        tot = count + n
        mean = mean + delta * n / tot
        var = (var * count + b_var * n + delta**2 * count * n / tot) / tot
        count = tot
    return mean, var, count


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_torch_running_norm_is_bit_identical_to_the_numpy_one(dtype):
    from morse.inner.normalize import RunningNorm

    rng = np.random.default_rng(0)
    batches = [
        (rng.normal(3.0, 2.0, size=(n, 5)) * rng.uniform(0.1, 100, 5)).astype(dtype) for n in (1, 7, 32, 513)
    ]
    norm = RunningNorm(5)
    outs = [norm(torch.from_numpy(x), update=True) for x in batches]
    mean, var, count = _numpy_running_norm(batches)
    assert (
        np.array_equal(norm.mean.numpy(), mean)
        and np.array_equal(norm.var.numpy(), var)
        and norm.count == count
    )
    want = np.clip((batches[-1] - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32)
    assert np.array_equal(outs[-1].numpy(), want)


@pytest.mark.parametrize("spec", ["cartpole-mo", "hopper"])
def test_gym_path_rollout_equals_stepping_the_envs_by_hand(spec):
    """The Gymnasium path through GymVecEnv stores exactly what the envs and the term functions give: the
    same float32 observations, term values and done flags, episode sums and success, step for step."""
    if spec == "hopper":
        pytest.importorskip("mujoco")
    from morse.inner.runner import _env_seed
    from morse.tasks import make_task
    from morse.tasks.task import Episode, evaluate_term

    task, n, steps = make_task(spec), 3, 150
    rng = np.random.default_rng(0)
    space = task.make_env().action_space
    acts = [torch.as_tensor(np.stack([space.sample() for _ in range(n)])) for _ in range(steps)]
    if isinstance(space, gym.spaces.Discrete):
        acts = [torch.as_tensor(rng.integers(0, 2, n)) for _ in range(steps)]
    it = iter(acts)
    runner = TaskRunner(task, n, seed=4)
    batch, records = runner.collect(lambda o: (next(it), torch.zeros(n)), steps, 0)
    runner.close()
    envs = [task.make_env() for _ in range(n)]
    obs = [np.asarray(e.reset(seed=_env_seed(4, 0, i))[0], np.float32) for i, e in enumerate(envs)]
    traces = [[] for _ in range(n)]
    want_records = []
    for t, a in enumerate(acts):
        for i, env in enumerate(envs):
            a_i = int(a[i]) if a.dim() == 1 else np.clip(a[i].numpy(), space.low, space.high)
            nxt, _, term, trunc, info = env.step(a_i)
            nxt = np.asarray(nxt, np.float32)
            vals = [evaluate_term(m, task.terms[m], obs[i], a_i, nxt, info, "") for m in task.term_names]
            assert np.array_equal(batch.obs[t, i].numpy(), obs[i])
            assert np.array_equal(batch.rewards[t, i, 1:].numpy(), np.asarray(vals, np.float32))
            assert float(batch.dones[t, i]) == float(term or trunc)
            traces[i].append((obs[i], a_i, info, vals))
            if term or trunc:
                tr = traces[i]
                terms = {m: np.asarray([v[j] for *_, v in tr]) for j, m in enumerate(task.term_names)}
                ep = Episode(np.asarray([o for o, *_ in tr]), np.asarray([x for _, x, *_ in tr]), nxt,
                             [f for *_, f, _ in tr], terms, bool(term), bool(trunc))  # fmt: skip
                ok = bool(task.success(ep))
                assert float(batch.rewards[t, i, 0]) == float(ok)
                want_records.append((ok, len(tr), {m: float(v.sum()) for m, v in terms.items()}))
                traces[i] = []
                nxt = np.asarray(env.reset()[0], np.float32)
            obs[i] = nxt
    assert want_records and [(r.success, r.length, r.term_sums) for r in records] == want_records
    assert np.array_equal(batch.last_obs.numpy(), np.stack(obs))
