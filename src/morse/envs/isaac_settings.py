"""The paper's training settings for its Isaac-half tasks (App. A, ``tab:hyperparameter``), shared by the
quadcopter, Go1 and YAM task factories."""

from __future__ import annotations

from typing import Any

#: rsl-rl's rollout length per env between updates.
N_STEPS = 24
#: PPO settings of App. A that all Isaac tasks share: the lr adapted to a KL of 0.01, value coefficient 1.0,
#: entropy 0.01, and 4 minibatches of a 50-env x 24-step batch.
SHARED_PPO = {"batch_size": 300, "desired_kl": 0.01, "vf_coef": 1.0, "ent_coef": 0.01}


def isaac_defaults(
    *,
    num_envs: int,
    episode_steps: int,
    total_steps: int,
    n_epochs: int,
    lr: float,
    grad_every: int,
    explore_every: int,
    min_try_epochs: int | None = None,
) -> dict[str, Any]:
    """A task's ``defaults`` under the paper's Isaac settings.

    Args:
        num_envs: Parallel envs of a run (the paper: 50).
        episode_steps: Control steps per episode.
        total_steps: Env steps per run.
        n_epochs: PPO epochs per batch (``tab:hyperparameter``).
        lr: PPO's initial learning rate (adapted to the KL target).
        grad_every: Epochs between weight steps.
        explore_every: Epochs between exploration checks.
        min_try_epochs: For a calibrated task, the explorer's minimum try (its calibration's
            ``try_epochs``): the ``morse`` gate then waits only for weights with ``P > 0`` and judges a try at
            ``P = 0`` once it has lasted this long (``wait_needs_success``, as the MuJoCo tasks'). None: the
            gate's defaults.

    Returns:
        The ``defaults`` dict of a :class:`~morse.tasks.task.Task`, a fresh ``ppo_config`` each call.
    """
    gate = {} if min_try_epochs is None else {"wait_needs_success": True, "min_try_epochs": min_try_epochs}
    return {
        **gate,
        "algo": "ppo",
        "n_envs": num_envs,
        "n_steps": N_STEPS,
        "grad_every": grad_every,
        "explore_every": explore_every,
        "episode_steps": episode_steps,
        "total_steps": total_steps,
        "ppo_config": {"n_epochs": n_epochs, "lr": lr, **SHARED_PPO},
    }
