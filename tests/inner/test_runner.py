"""The runner: unbiased training-time success, evaluation as users measure it, rollout-length checks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tests.coin import LONG, P_SUCCESS, CoinEnv, binomial_halfwidth, coin_task

from morse.inner.runner import TaskRunner, _env_seed, _eval_seed
from morse.tasks.task import TaskError
from morse.trainer.config import TrainConfig
from morse.trainer.trainer import Trainer


def _zeros(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(obs.shape[0], 1), torch.zeros(obs.shape[0])


def test_start_order_recovers_the_success_probability_where_finish_order_does_not():
    """32 envs, failures end after 2-12 steps, successes run 40: the released episodes (start order) estimate
    p within its 99 % CI; the first episodes to *finish* (the old rule) are mostly the short failures."""
    runner = TaskRunner(coin_task(), 32, seed=3)
    released, finished = [], []
    for epoch in range(24):  # 16-step rollouts: episodes span rollouts
        _, recs = runner.collect(_zeros, 16, epoch)
        finished += recs
        released += runner.take_released()
    starts = [s for s, _ in released]
    assert starts == sorted(starts) and len(released) > 300
    rate = np.mean([r.success for _, r in released])
    assert abs(rate - P_SUCCESS) < binomial_halfwidth(P_SUCCESS, len(released))
    first = np.mean([r.success for r in finished[:32]])  # "the first n episodes that finish", n = 32
    assert first < P_SUCCESS - binomial_halfwidth(P_SUCCESS, 32)
    runner.close()


def test_trainer_perf_is_unbiased_and_counts_only_episodes_started_since_the_last_jump():
    task = coin_task()
    cfg = TrainConfig(
        task="coin", method="constant", total_steps=32 * 16 * 30, n_envs=32, n_steps=16, perf_episodes=400,
        init_weights={"task": 1.0, "alive": 0.0}, eval_episodes=0,
    )  # fmt: skip
    tr = Trainer(cfg, task)
    for _ in range(cfg.n_epochs):
        tr.run_epoch()
    assert len(tr.outer.recent) == 400  # the most recent perf_episodes
    assert abs(tr.perf() - P_SUCCESS) < binomial_halfwidth(P_SUCCESS, 400)
    seen, take = [], tr.runner.take_released
    tr.runner.take_released = lambda: (out := take(), seen.extend(out))[0]
    tr.outer.jump(tr, np.array([1.0, 0.0]), reset_policy=False)
    assert tr.outer.recent_since == 30 * 16 and not tr.outer.recent
    for _ in range(5):
        tr.run_epoch()
    since = [r.success for s, r in seen if s >= 30 * 16]
    assert len(since) < len(seen)  # episodes in progress at the jump were released after it, not counted
    assert list(tr.outer.recent) == since
    tr.runner.close()


def test_evaluation_runs_exactly_n_fresh_episodes_one_per_slot_per_round():
    runner = TaskRunner(coin_task(), 32, seed=0)
    eps = runner.evaluation_episodes(lambda o: torch.zeros(o.shape[0], 1), 40, seed=7)
    assert [(r, i) for r, i, _ in eps] == [(0, i) for i in range(32)] + [(1, i) for i in range(8)]
    again = runner.evaluation_episodes(lambda o: torch.zeros(o.shape[0], 1), 40, seed=7)
    assert [r.success for *_, r in eps] == [r.success for *_, r in again]  # reproducible
    # Evaluation seeds are a stream of their own, disjoint from the training resets'.
    train_seeds = {_env_seed(0, e, i) for e in range(200) for i in range(32)}
    assert not train_seeds & {_eval_seed(0, r, i) for r in range(10) for i in range(32)}
    runner.close()


def test_deterministic_evaluation_recovers_p_and_leaves_training_untouched():
    """Success needs every |a| <= 0.5: the mean action (0) succeeds at rate p, sampled actions (std 1) ~never.
    An evaluation in the middle of training changes neither the episodes in progress nor any RNG stream."""
    task = coin_task(success=lambda ep: ep.truncated and bool(np.all(np.abs(ep.actions) <= 0.5)))
    cfg = TrainConfig(task="coin", method="constant", total_steps=32 * 16 * 4, n_envs=32, n_steps=16)

    def run(evaluate: bool) -> tuple[Trainer, dict, float | None]:
        tr = Trainer(cfg, task)  # seeds torch's global stream: the two runs draw the same actions
        with torch.no_grad():
            tr.learner.actor.net[-1].weight.zero_()
            tr.learner.actor.net[-1].bias.zero_()
        tr.run_epoch()  # episodes are in progress after it (16-step rollouts, 40-step successes)
        rate = tr.evaluate(320) if evaluate else None
        return tr, tr.run_epoch(), rate

    (a, row_a, rate), (b, row_b, _) = run(True), run(False)
    assert abs(rate - P_SUCCESS) < binomial_halfwidth(P_SUCCESS, 320)
    keep = ("episodes", "success_rate", "perf", "terms")
    assert {k: row_a[k] for k in keep} == {k: row_b[k] for k in keep}
    pairs = zip(a.learner.actor.parameters(), b.learner.actor.parameters(), strict=True)
    assert all(torch.equal(x, y) for x, y in pairs)
    assert a.runner.evaluate(a.learner.act, 64, seed=0) < 0.05  # sampled actions: the std's noise is scored
    a.runner.close()
    b.runner.close()


def test_evaluation_keeps_the_observation_normalisation_frozen():
    task = coin_task()
    cfg = TrainConfig(task="coin", method="constant", algo="ppo", total_steps=512, n_envs=8, n_steps=16)
    tr = Trainer(cfg, task)
    tr.run_epoch()
    before = tr.learner.obs_norm.state_dict()
    tr.evaluate(16)
    after = tr.learner.obs_norm.state_dict()
    assert after["count"] == before["count"] and np.array_equal(after["mean"], before["mean"])
    tr.runner.close()


def test_rollouts_that_cannot_hold_an_episode_are_refused_without_persistent_episodes():
    with pytest.raises(
        ValueError, match=rf"episodes last up to {LONG} steps \(the env's time limit\) but n_steps=16"
    ):
        TaskRunner(coin_task(), 4, seed=0, persistent=False, n_steps=16)
    TaskRunner(coin_task(), 4, seed=0, persistent=True, n_steps=16).close()  # they finish in a later one
    TaskRunner(coin_task(), 4, seed=0, persistent=False, n_steps=LONG).close()


def test_no_finished_episode_within_the_episode_limit_warns():
    class Endless(CoinEnv):
        def step(self, action):
            return np.zeros(1, dtype=np.float32), 0.0, False, False, {}

    task = coin_task()
    task.make_env = Endless  # no TimeLimit: the limit is Task.defaults['episode_steps']
    task.defaults["episode_steps"] = 24
    runner = TaskRunner(task, 2, seed=0)
    runner.collect(_zeros, 16, 0)
    with pytest.warns(RuntimeWarning, match=r"task 'coin': no episode has finished in the last 32 steps.*"
                      r"n_steps=16 per rollout, episode limit 24"):  # fmt: skip
        runner.collect(_zeros, 16, 1)
    runner.close()


def test_evaluation_names_an_episode_that_never_ends():
    task = coin_task()
    task.make_env = lambda: gym.wrappers.TimeLimit(CoinEnv(), 10**6)
    runner = TaskRunner(task, 2, seed=0)
    runner.max_episode_steps = 5  # as if the task declared a shorter limit than the env has
    with pytest.raises(TaskError, match=r"evaluation round 0: the episodes of slots \[.*\] ran 5 steps"):
        runner.evaluate(lambda o: torch.zeros(o.shape[0], 1), 2, seed=0)
    runner.close()


@pytest.mark.parametrize(
    ("workers", "backend"), [(0, "local"), (1, "local"), (0, "gym-sync"), (0, "gym-async")]
)
def test_runner_state_continues_the_episodes_in_progress(workers, backend):
    """A runner restored from another's state (mid-episode) steps on exactly as the original does; the
    async vector env cannot hand its envs' states over, so its episodes restart (and the load says so)."""
    from morse.tasks.registry import make_task

    task = make_task("cartpole-mo")
    act = lambda o: (torch.as_tensor((o[:, 2] > 0).long()), torch.zeros(o.shape[0]))  # noqa: E731
    a = TaskRunner(task, 4, seed=1, env_workers=workers, env_backend=backend)
    b = TaskRunner(task, 4, seed=1, env_workers=workers, env_backend=backend)
    a.collect(act, 30, 0)
    exact = b.load_state_dict(a.state_dict())
    assert exact == (backend != "gym-async")
    if exact:
        (ba, ra), (bb, rb) = a.collect(act, 50, 1), b.collect(act, 50, 1)
        assert torch.equal(ba.obs, bb.obs) and torch.equal(ba.rewards, bb.rewards)
        assert [r.length for r in ra] == [r.length for r in rb] and a.take_released() == b.take_released()
    a.close()
    b.close()


def test_rollout_records_the_final_observation_of_each_time_limit_truncation():
    """Coin successes hit the 40-step limit (final obs 1.0, then reset to 0); failures terminate and are not
    bootstrapped: the batch lists exactly the truncated steps, with the pre-reset observation."""
    runner = TaskRunner(coin_task(), 8, seed=5)
    batch, recs = runner.collect(_zeros, 3 * LONG, 0)
    idx = batch.truncated_index
    assert idx.shape[0] == sum(r.success for r in recs) > 0
    assert torch.all(batch.dones[idx[:, 0], idx[:, 1]] == 1.0)
    torch.testing.assert_close(batch.truncated_obs, torch.ones(idx.shape[0], 1))
    n_done = int(batch.dones.sum())
    assert n_done > idx.shape[0]  # the terminated failures are not in the list
    runner.close()
