"""The ``reach`` and ``lift`` tasks: the paper's Reach-Franka and Lift-Franka on mjlab's YAM arm
(:mod:`morse.envs.yam`), with Isaac Lab's weights as the Oracle."""

from __future__ import annotations

from morse.envs.isaac_settings import isaac_defaults
from morse.envs.yam import TASKS, LiftCriteria, ReachCriteria, YamEnvs, YamParams
from morse.envs.yam_model import yam_xml
from morse.envs.yam_terms import ISAAC_SCALES, LIFT_TERMS, REACH_TERMS
from morse.tasks.task import Task, TaskError

#: The paper's criteria (``tab:definition``), read as in :mod:`morse.envs.yam`'s docstring.
TABLE_CRITERIA = {
    "reach": ReachCriteria(position_error=0.2, fine_shortfall=0.5, orientation_error=0.6, action_rate=100.0),
    "lift": LiftCriteria(object_error=0.22, action_rate=25000.0),
}
#: The criteria in use, per task: calibrated by the paper's protocol (``morse experiment isaac --calibrate``,
#: deterministic evaluation of the trained Oracle; ``results/calibration_yam/calibration.json``) for reach;
#: the table's for lift, until its calibration.
CRITERIA = {
    "reach": ReachCriteria(
        position_error=0.037, fine_shortfall=0.33, orientation_error=0.3, action_rate=2200.0
    ),
    "lift": TABLE_CRITERIA["lift"],
}
#: Env steps per run, per task: reach by :func:`morse.benchmarks.calibration.budget` from its calibration
#: (``results/calibration_yam/calibration.json``); lift the uncalibrated tasks' 10M (as the Go1's) until its
#: calibration measures them.
BUDGET = {"reach": 6_000_000, "lift": 10_000_000}
#: The explorer's minimum try per calibrated task (the task default ``min_try_epochs``): its calibration's
#: ``try_epochs`` (the Oracle's epochs to 80 % success on its median seed); lift keeps the gate's defaults.
MIN_TRY_EPOCHS = {"reach": 1248}
#: ``tab:hyperparameter``: PPO epochs, weight-step interval and exploration interval (in epochs).
SCHEDULE = {"reach": (20, 20, 250), "lift": (20, 50, 500)}

LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}
TERMS = {"reach": REACH_TERMS, "lift": LIFT_TERMS}


def oracle(task: str) -> dict[str, float]:
    """Isaac Lab's weights divided by their largest (reach: by 0.2, lift: by 16), so that they fit both
    boxes with their ratios kept; the terms carry the penalties' signs."""
    scales = ISAAC_SCALES[task]
    top = max(scales.values())
    return {n: scales[n] / top for n in TERMS[task]}


def yam_task(
    task: str = "reach",
    level: str = "easy",
    criteria: ReachCriteria | LiftCriteria | None = None,
    num_envs: int = 50,
) -> Task:
    """The paper's Reach-Franka (``task="reach"``) or Lift-Franka (``"lift"``) on mjlab's YAM arm.

    Training defaults follow the paper's Isaac settings (App. A, ``tab:hyperparameter``): 50 parallel envs,
    lr 1e-3 adapted to a KL of 0.01, value coefficient 1.0, entropy 0.01, 20 PPO epochs per batch of 24
    steps (rsl-rl's), a weight step every 20 (lift: 50) epochs and an exploration check every 250 (500).

    Args:
        task: ``"reach"`` or ``"lift"``.
        level: ``"easy"`` (weights in ``[0, 1]``) or ``"hard"`` (``[-1, 1]``).
        criteria: The success test (default :data:`CRITERIA` of ``task``).
        num_envs: The default ``n_envs`` of a run.

    Raises:
        TaskError: Unknown task or level, or the YAM model is not installed (names the fix).
    """
    if task not in TASKS:
        raise TaskError(f"task 'yam': must be one of {', '.join(TASKS)}, got {task!r}")
    if level not in LEVELS:
        raise TaskError(f"task {task!r}: unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    expected = LiftCriteria if task == "lift" else ReachCriteria
    if criteria is not None and not isinstance(criteria, expected):
        raise TaskError(
            f"task {task!r}: criteria must be a {expected.__name__}, got {type(criteria).__name__}"
        )
    yam_xml(task)  # fail now, naming the fix, rather than at the first env
    crit = criteria or CRITERIA[task]
    p = YamParams()
    n_epochs, grad_every, explore_every = SCHEDULE[task]

    def make_vec_env(n: int, seed: int, device: str) -> YamEnvs:
        return YamEnvs(n, seed, device, task=task, criteria=crit)

    limits = ", ".join(f"{k} < {v}" for k, v in vars(crit).items())
    what = "reach a goal pose" if task == "reach" else "lift a cube to a goal point"
    return Task(
        name=f"{task}-{level}",
        make_vec_env=make_vec_env,
        terms=TERMS[task],
        bounds=LEVELS[level],
        oracle=oracle(task),
        description=f"mjlab's YAM arm: {what} in {p.episode_steps} steps; survive, {limits}",
        defaults=isaac_defaults(
            num_envs=num_envs,
            episode_steps=p.episode_steps,
            total_steps=BUDGET[task],
            n_epochs=n_epochs,
            lr=1e-3,
            grad_every=grad_every,
            explore_every=explore_every,
            min_try_epochs=MIN_TRY_EPOCHS.get(task),
        ),
    )
