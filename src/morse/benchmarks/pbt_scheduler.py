"""The scheduler side of a PBT sweep (:mod:`morse.benchmarks.pbt`): Ray Tune's
:class:`~ray.tune.schedulers.PopulationBasedTraining` with ``synch=True``. After every interval Ray's PBT
lets the bottom quarter of the population (by ``P``) *exploit* a member of the top quarter (the member
restarts from the donor's checkpoint), and *explore* perturbs the donor's weights (Ray's defaults: per
component, resampled uniformly in the task's bounds with probability 0.25, else multiplied by 0.8 or 1.2;
then clipped to the bounds). Ray's PBT draws its decisions from Python's ``random``, which Ray's event loop
also consumes (it shuffles futures), so seeding it once per sweep does not fix them: :func:`seeded_pbt`
reseeds a private ``random`` state from ``(seed, sync step)`` at every decision and breaks ties in the score
by member index. With ``synch=True`` decisions happen only when every member has reported at the same step,
so two runs of one sweep give identical rows whatever the order in which Ray schedules the members (tested,
four members on two CPUs). Every report reaches the driver through a Tune callback (:func:`_recorder`),
which appends it to ``<runs-dir>/<env>_<level>_s<seed>/reports.jsonl`` (the driver alone writes it).
"""

from __future__ import annotations

import json
import random
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.pbt_member import member_index

#: Ray's PBT defaults, written into every row: the share of the population that exploits (and is
#: exploited), the probability that explore resamples a component, the factors it otherwise multiplies by.
QUANTILE, RESAMPLE, FACTORS = 0.25, 0.25, (1.2, 0.8)


class UniformResample:
    """Explore's resampling distribution of one weight: uniform in ``[lo, hi]`` from Python's ``random``
    (the stream :func:`seeded_pbt` seeds; Tune's own ``tune.uniform`` would draw from numpy's)."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = float(lo), float(hi)

    def __call__(self) -> float:
        return random.uniform(self.lo, self.hi)


class ClipWeights:
    """Tune's ``custom_explore_fn``: after explore, each weight clipped into the task's bounds."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = float(lo), float(hi)

    def __call__(self, config: dict[str, Any]) -> dict[str, Any]:
        w = config["weights"]
        return {**config, "weights": {n: min(max(float(v), self.lo), self.hi) for n, v in w.items()}}


def mutations(names: Sequence[str], bounds: tuple[float, float]) -> dict[str, Any]:
    """PBT's ``hyperparam_mutations``: every weight component, resampled within ``bounds``."""
    return {"weights": {n: UniformResample(*bounds) for n in names}}


def decision_seed(seed: int, step: Any) -> int:
    """The seed of PBT's decisions at one sync step of the sweep of ``seed``."""
    return int(np.random.SeedSequence([seed, int(step or 0)]).generate_state(1)[0])


def seeded_pbt(seed: int, **kwargs: Any) -> Any:
    """Ray Tune's ``PopulationBasedTraining(**kwargs)`` (``synch=True``) with three changes.

    Its decisions draw from a ``random`` state seeded from ``(seed, the reported step)`` at every result,
    the process's own ``random`` state left as it was: Ray's event loop shuffles its futures with Python's
    ``random`` a timing-dependent number of times, so a generator seeded once gives other exploit/explore
    draws from run to run.

    Ties in the score are broken by member index (Ray breaks them in the order it added the trials, which a
    restore changes).

    It picks up where a restored experiment stopped: :meth:`ray.tune.Tuner.restore` restores the trials but
    not the scheduler, whose fresh state (no member has reported; the next sync at the first interval) then
    stalls synchronous PBT for good once the members report past it (no member is below the next sync
    point). Before the first trial runs, each restored member's last report sets its PBT state (time,
    score), the last sync point is taken to be the earliest of them (its decisions were made: they are made
    when the last member reports) and the next one an interval later.
    """
    from ray.tune.schedulers import PopulationBasedTraining

    class SeededPBT(PopulationBasedTraining):
        def __init__(self, **kw: Any) -> None:
            super().__init__(**kw)
            self._picked_up = False

        def on_trial_add(self, tune_controller: Any, trial: Any) -> None:
            super().on_trial_add(tune_controller, trial)
            # PBT ranks the members by score, ties in the order of this dict: keep it the members' order
            # (a restore re-adds the trials most recently active first).
            self._trial_state = dict(
                sorted(self._trial_state.items(), key=lambda kv: member_index(str(kv[0])))
            )

        def on_trial_result(self, tune_controller: Any, trial: Any, result: dict) -> str:
            outer = random.getstate()
            random.seed(decision_seed(seed, result.get(self._time_attr)))
            try:
                return super().on_trial_result(tune_controller, trial, result)
            finally:
                random.setstate(outer)

        def choose_trial_to_run(self, tune_controller: Any) -> Any:
            if not self._picked_up:
                self._picked_up = True
                self._pick_up(tune_controller.get_trials())
            return super().choose_trial_to_run(tune_controller)

        def _pick_up(self, trials: list) -> None:
            times = {t: t.last_result[self._time_attr] for t in trials if self._time_attr in t.last_result}
            if not times:  # a fresh experiment
                return
            last_sync = min(times.values()) if len(times) == len(trials) else 0
            for t, time in times.items():
                state = self._trial_state[t]
                state.last_train_time, state.last_perturbation_time = time, last_sync
                if self._metric in t.last_result:
                    state.last_score = self._metric_op * t.last_result[self._metric]
                    state.last_result = t.last_result
            self._next_perturbation_sync = max(
                self._next_perturbation_sync, last_sync + self._perturbation_interval
            )

    return SeededPBT(**kwargs)


#: What a member reports after each interval (beside Tune's own fields), as ``reports.jsonl`` keeps it.
REPORT_KEYS = (
    "member",
    "env_steps",
    "score",
    "weights",
    "donor",
    "start",
    "end_state",
    "epochs",
    "eval_success",
)


def _recorder(path: Path) -> Any:
    """A Tune callback that appends every member's report (with its ``member`` and ``env_steps``) to
    ``path`` as one JSON line, in the driver."""
    from ray import tune

    keys = REPORT_KEYS

    class Recorder(tune.Callback):
        def on_trial_result(
            self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
        ) -> None:
            row = {k: result[k] for k in keys if k in result}
            with open(path, "a") as fh:
                fh.write(json.dumps(row) + "\n")
                fh.flush()

    return Recorder()


def read_reports(path: Path) -> dict[int, list[dict[str, Any]]]:
    """Per member, its reports by env step: a report made again (an interval re-run after a failure or a
    resume) replaces the earlier one; a line cut short by a crash is skipped."""
    by: dict[int, dict[int, dict[str, Any]]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            by.setdefault(int(r["member"]), {})[int(r["env_steps"])] = r
    return {m: [rs[s] for s in sorted(rs)] for m, rs in sorted(by.items())}
