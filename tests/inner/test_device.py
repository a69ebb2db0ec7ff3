"""Training on a CUDA device: the rollout, PPO, REINFORCE and the hypergradient run there, for a pure-torch
VecEnv and for the Gymnasium path, and agree with the CPU up to rounding. Skipped without a GPU."""

from __future__ import annotations

import pytest
import torch
from tests.pointmass import pointmass_task
from tests.vec_pointmass import vec_pointmass_task

from morse.trainer.api import run_training, train
from morse.trainer.config import TrainConfig
from morse.trainer.hyperstep import hyper_step
from morse.trainer.trainer import Trainer

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (none on this machine)")
KW = dict(total_steps=16 * 40 * 4, n_envs=16, n_steps=40, eval_episodes=32)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message given where there is no GPU")
def test_cuda_without_a_gpu_is_refused_clearly():
    with pytest.raises(ValueError, match=r"device='cuda': this torch build or machine has no CUDA device"):
        Trainer(TrainConfig(task="pointmass", device="cuda", **KW), pointmass_task())


def test_unknown_devices_are_refused():
    with pytest.raises(ValueError, match=r"device must be 'cpu' or 'cuda\[:index\]', got 'meta'"):
        TrainConfig(device="meta")
    with pytest.raises(ValueError, match=r"device must be a torch device"):
        TrainConfig(device="gpu!")


@cuda
@pytest.mark.parametrize("task", [vec_pointmass_task, pointmass_task], ids=["vec-env", "gymnasium"])
@pytest.mark.parametrize("algo", ["ppo", "reinforce"])
def test_training_runs_on_the_gpu(task, algo):
    kw = dict(method="morse", algo=algo, explore_every=2, device="cuda", **KW)
    tr = Trainer(TrainConfig(task="pm", **kw), task())
    batch, _ = tr.runner.collect(tr.learner.act, tr.cfg.n_steps, 0, tr.learner.transform_obs)
    assert batch.obs.is_cuda and batch.rewards.is_cuda and batch.actions.is_cuda
    assert all(p.is_cuda for p in tr.learner.actor.parameters()) and tr.weights.coef.is_cuda
    res = train(task(), **kw)
    assert len(res.history) == 4 and 0.0 <= res.success_rate <= 1.0
    assert all(torch.isfinite(torch.tensor(list(res.weights.values()))))


@cuda
def test_resume_is_exact_on_the_gpu(tmp_path):
    cfg = TrainConfig(task="vec-pointmass", method="morse", algo="ppo", total_steps=16 * 30 * 6, seed=2,
                      n_envs=16, n_steps=30, explore_every=2, checkpoint_every=2, eval_episodes=16,
                      learner={"batch_size": 120}, device="cuda")  # fmt: skip
    task = vec_pointmass_task()
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=3)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("epoch_s", "outer_s")} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history) and resumed.weights == full.weights


@cuda
@pytest.mark.parametrize("algo", ["ppo", "reinforce"])
def test_the_gpu_computes_what_the_cpu_computes_on_the_same_batch(algo):
    """One CPU rollout, prepared and differentiated on both devices: values, advantages, the inner update's
    statistics and the hypergradient's weight step agree up to float32 rounding."""
    task = pointmass_task()
    kw = dict(task="pm", method="gradient", algo=algo, seed=0, **KW)
    cpu, gpu = Trainer(TrainConfig(**kw), task), Trainer(TrainConfig(device="cuda", **kw), task)
    cpu.runner.collect(cpu.learner.act, 40, 0, cpu.learner.transform_obs)  # P > 0 after some training
    gpu.learner.load_state_dict(cpu.learner.state_dict())
    gpu.weights.load_state_dict(cpu.weights.state_dict())
    batch, _ = cpu.runner.collect(cpu.learner.act, 40, 1, cpu.learner.transform_obs)
    batch.rewards[-1, :, 0] = 1.0  # task signal for the hypergradient
    moved = batch.to("cuda")  # before prepare, which bootstraps the rewards in place
    b_cpu, b_gpu = cpu.learner.prepare(batch), gpu.learner.prepare(moved)
    for name in ("values", "advantages", "returns"):
        torch.testing.assert_close(getattr(b_gpu, name).cpu(), getattr(b_cpu, name), rtol=1e-4, atol=1e-5)
    s_cpu = hyper_step(cpu.learner, cpu.weights, cpu.weight_opt, cpu.cfg, b_cpu)
    s_gpu = hyper_step(gpu.learner, gpu.weights, gpu.weight_opt, gpu.cfg, b_gpu)
    assert s_cpu.updates == s_gpu.updates and s_cpu.norm == pytest.approx(s_gpu.norm, rel=1e-3)
    torch.testing.assert_close(gpu.weights.coef.cpu(), cpu.weights.coef, rtol=1e-4, atol=1e-5)
