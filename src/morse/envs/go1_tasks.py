"""The Go1 velocity tasks: ``go1-2obj`` / ``go1-9obj`` (the paper's Unitree-A1 rows, :mod:`morse.envs.go1`)
and ``go1-13obj`` (all 13 terms of mjlab's own Go1 task, :mod:`morse.envs.go1_mjlab`), with their Oracles,
criteria and training defaults."""

from __future__ import annotations

from morse.envs.go1 import TERMS, Criteria, Go1Envs, Go1Params
from morse.envs.go1_mjlab import Go1MjlabEnvs
from morse.envs.go1_mjlab_terms import MJLAB_SCALES, TERMS_13OBJ
from morse.envs.go1_model import go1_xml
from morse.envs.go1_terms import ISAAC_SCALES
from morse.envs.isaac_settings import isaac_defaults
from morse.tasks.task import Task, TaskError

#: Every Go1 task's terms, by ``n_obj``.
ALL_TERMS = {**TERMS, 13: TERMS_13OBJ}
#: The paper's criteria (``tab:definition``, both A1 rows), read as :class:`Criteria`
#: (:mod:`morse.envs.go1`'s docstring); ``go1-13obj`` keeps them.
TABLE_CRITERIA = Criteria(tracking_error=0.22, action_rate=40.0)
#: The criteria in use, per task: the table's until ``morse experiment isaac --calibrate`` calibrates them by
#: the paper's protocol (deterministic evaluation of the trained Oracle).
CRITERIA = {2: TABLE_CRITERIA, 9: TABLE_CRITERIA, 13: TABLE_CRITERIA}
#: Env steps per run, until the calibration measures the Oracle's steps to 80 % success.
BUDGET = 10_000_000

#: Weight boxes of the two levels (as the other tasks': the paper's Easy and Hard).
LEVELS = {"easy": (0.0, 1.0), "hard": (-1.0, 1.0)}


def oracle(n_obj: int) -> dict[str, float]:
    """The configured weights divided by their largest, so that they fit both boxes with their ratios kept:
    the table's (Isaac Lab's A1 scales; 2obj: by 1.5, 9obj: by 2.5) or, for 13obj, mjlab's Go1 weights (by
    2; its three weight-0 terms stay 0). The terms carry the penalties' signs."""
    names = ALL_TERMS[n_obj]
    scales = MJLAB_SCALES if n_obj == 13 else ISAAC_SCALES
    top = max(scales[n] for n in names)
    return {n: scales[n] / top for n in names}


def go1_task(
    n_obj: int = 2, level: str = "easy", criteria: Criteria | None = None, num_envs: int = 50
) -> Task:
    """Unitree Go1 (mjlab's model) tracking velocity commands for 250 steps: the paper's Unitree-A1-2obj /
    -9obj (``n_obj`` 2, 9) or mjlab's 13 terms (13).

    Training defaults follow the paper's Isaac settings (App. A, ``tab:hyperparameter``): 50 parallel envs,
    lr 1e-3 adapted to a KL of 0.01, value coefficient 1.0, entropy 0.01, 20 PPO epochs per batch of 24
    steps (rsl-rl's), a weight step every 20 epochs and an exploration check every 250.

    Args:
        n_obj: 2, 9 or 13.
        level: ``"easy"`` (weights in ``[0, 1]``) or ``"hard"`` (``[-1, 1]``).
        criteria: The success test (default :data:`CRITERIA` of ``n_obj``).
        num_envs: The default ``n_envs`` of a run.

    Raises:
        TaskError: Unknown ``n_obj`` or level, or the Go1 model is not installed (names the fix).
    """
    name = f"go1-{n_obj}obj"
    if n_obj not in ALL_TERMS:
        raise TaskError(f"task 'go1': n_obj must be 2, 9 or 13, got {n_obj!r}")
    if level not in LEVELS:
        raise TaskError(f"task {name!r}: unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    go1_xml(name)  # fail now, naming the fix, rather than at the first env
    crit = criteria or CRITERIA[n_obj]
    p = Go1Params()
    env_class = Go1MjlabEnvs if n_obj == 13 else Go1Envs
    source = "mjlab's Go1 terms" if n_obj == 13 else "Isaac Lab A1 terms"

    def make_vec_env(n: int, seed: int, device: str) -> Go1Envs:
        return env_class(n, seed, device, n_obj=n_obj, criteria=crit)

    return Task(
        name=f"{name}-{level}",
        make_vec_env=make_vec_env,
        terms=ALL_TERMS[n_obj],
        bounds=LEVELS[level],
        oracle=oracle(n_obj),
        description=(
            f"mjlab's Unitree Go1 tracking velocity commands, {n_obj} {source}, {p.episode_steps} steps: "
            f"survive, mean |v*_xy - v_xy| < {crit.tracking_error} m/s, sum |a_t - a_t-1|^2 < "
            f"{crit.action_rate}"
        ),
        defaults=isaac_defaults(
            num_envs=num_envs,
            episode_steps=p.episode_steps,
            total_steps=BUDGET,
            n_epochs=20,
            lr=1e-3,
            grad_every=20,
            explore_every=250,
        ),
    )
