"""``morse experiment sweep --search pbt``: exploit clones the donor's checkpoint, explore stays in the
bounds, env steps to the target on the population's clock, the command end to end, reproducible, resumable."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from morse.benchmarks.pbt import SWEEP_FILE, _claim
from morse.benchmarks.pbt_member import member_config, open_member, save_member, state_digest
from morse.benchmarks.pbt_report import population_curve, sweep_row
from morse.benchmarks.pbt_scheduler import FACTORS, RESAMPLE, ClipWeights, mutations
from morse.benchmarks.speed import first_crossing
from morse.cli import main

ROOT = Path(__file__).resolve().parents[2]
POINTMASS = f"{ROOT / 'tests' / 'pointmass.py'}:pointmass_task"
NAMES = ["task", "survival", "forward", "ctrl"]  # Hopper's weights, bounds [-1, 1]
TIMING = ("epoch_s", "outer_s")


def _args(tmp_path: Path, population: int = 2, member_steps: int = 160, interval_steps: int = 80) -> dict:
    return {
        "env": "hopper",
        "level": "hard",
        "population": population,
        "member_steps": member_steps,
        "interval_steps": interval_steps,
        "target": 0.8,
        "runs_dir": str(tmp_path / "runs"),
        "overrides": {"n_envs": 2, "n_steps": 20, "eval_episodes": 2},
        "command": "test",
    }


def _untimed(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster of 2 CPUs for this module (the command joins it instead of starting one)."""
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_exploit_continues_the_donors_learner_under_the_new_weights(tmp_path):
    args = _args(tmp_path)
    donor_cfg = member_config(args, 0, 1, dict.fromkeys(NAMES, 0.5))
    donor, lineage, who = open_member(donor_cfg, 1, None)
    assert (lineage, who) == ([], None)
    rows = [donor.run_epoch() for _ in range(2)]
    save_member(tmp_path / "ck", donor, donor_cfg, 1, rows)
    saved = state_digest(donor.learner.state_dict())
    # What the donor does next, from its checkpoint.
    own, _, who = open_member(donor_cfg, 1, tmp_path / "ck")
    assert who is None
    next_of_donor = own.run_epoch()

    new = {"task": -0.25, "survival": 0.75, "forward": 1.0, "ctrl": -1.0}
    clone, lineage, who = open_member(member_config(args, 0, 0, new), 0, tmp_path / "ck")
    assert who == 1
    assert [r["env_steps"] for r in lineage] == [r["env_steps"] for r in rows]  # the donor's lineage
    # Policy, critic, optimiser moments, normalisers and minibatch stream: the donor's, bit for bit.
    assert state_digest(clone.learner.state_dict()) == saved
    assert (clone.epoch, clone.log.env_steps) == (donor.epoch, donor.log.env_steps)
    assert np.allclose(clone.weights.constant(), list(new.values()))
    assert clone.perf() is None  # P counts only episodes under the new weights
    # Same policy and envs, but the clone samples its own actions: its next rollout is not the donor's.
    assert clone.run_epoch()["terms"] != next_of_donor["terms"]


def test_a_member_continues_its_own_checkpoint_bit_for_bit(tmp_path):
    cfg = member_config(_args(tmp_path), 0, 1, dict.fromkeys(NAMES, 0.5))
    straight, _, _ = open_member(cfg, 1, None)
    full = [straight.run_epoch() for _ in range(4)]
    first, _, _ = open_member(cfg, 1, None)
    part = [first.run_epoch() for _ in range(2)]
    save_member(tmp_path / "ck", first, cfg, 1, part)
    resumed, lineage, who = open_member(cfg, 1, tmp_path / "ck")
    assert who is None and _untimed(lineage) == _untimed(json.loads(json.dumps(part)))
    rest = [resumed.run_epoch() for _ in range(2)]
    assert _untimed(json.loads(json.dumps(part + rest))) == _untimed(json.loads(json.dumps(full)))


def test_explore_perturbs_and_clips_within_the_bounds():
    pbt = pytest.importorskip("ray.tune.schedulers.pbt")
    lo, hi = -1.0, 1.0
    muts, clip = mutations(NAMES, (lo, hi)), ClipWeights(lo, hi)
    config = {"lineage": 0, "weights": {"task": 0.95, "survival": -0.95, "forward": 0.0, "ctrl": 0.5}}
    random.seed(0)
    ops, clipped = set(), 0
    for _ in range(300):
        new, op = pbt._explore(config, muts, RESAMPLE, FACTORS, clip)
        assert set(new["weights"]) == set(NAMES) and new["lineage"] == 0
        assert all(lo <= v <= hi for v in new["weights"].values())
        ops |= set(op["weights"].values())
        clipped += new["weights"]["task"] == hi  # 0.95 * 1.2, clipped
    assert ops == {"resample", "* 1.2", "* 0.8"} and clipped > 0


def test_steps_to_target_are_counted_on_the_populations_clock():
    curves = [[[40, 0.0], [80, 0.5], [120, 0.9]], [[40, None], [80, 0.85], [120, 0.2]]]
    curve = population_curve(curves)
    assert curve == [[80, 0.0], [160, 0.85], [240, 0.9]]  # two members: 2 x their steps
    assert first_crossing([curve], 0.8) == 160
    # A member that stopped early counts only the steps it took.
    assert population_curve([[[40, 0.0]], [[40, 0.0], [80, 1.0]]]) == [[80, 0.0], [120, 1.0]]


def _report(member, steps, score, weights, donor=None, epochs=(), **extra):
    return {
        "member": member,
        "env_steps": steps,
        "score": score,
        "weights": weights,
        "donor": donor,
        "start": {"env_steps": steps - 80, "state": f"s{member}{steps}"},
        "end_state": f"e{member}{steps}",
        "epochs": [list(e) for e in epochs],
        **extra,
    }


def test_the_row_takes_the_first_crossing_of_any_member_and_picks_by_final_score(tmp_path):
    args = {**_args(tmp_path), "epochs": 4, "steps_per_epoch": 40, "interval_epochs": 2}
    w0, w1 = dict.fromkeys(NAMES, 0.1), dict.fromkeys(NAMES, 0.9)
    reports = {
        0: [
            _report(0, 80, 0.0, w0, epochs=[[40, 0.0], [80, 0.0]]),
            _report(0, 160, 0.9, w1, donor=1, epochs=[[120, 0.5], [160, 0.9]], eval_success=0.75),
        ],
        1: [
            _report(1, 80, 0.5, w1, epochs=[[40, 0.1], [80, 0.5]]),
            _report(1, 160, 0.4, w1, epochs=[[120, 0.85], [160, 0.4]], eval_success=1.0),
        ],
    }
    row = sweep_row(args, 0, reports)
    assert row["steps_to_target"] == 240  # member 1 at its step 120: both members have taken 120
    assert row["env_steps"] == 320 and row["curve"][-1] == [320, 0.9]
    assert row["best_member"] == 0 and row["best_success"] == 0.75  # PBT's pick: the best final P
    assert row["exploits"] == 1
    assert row["members"][0]["exploits"] == [{"env_steps": 80, "donor": 1, "weights": w1, "state": "s0160"}]
    assert row["members"][0]["initial_weights"] == w0


def test_a_sweep_folder_of_other_code_is_refused_and_one_of_other_settings_set_aside(tmp_path):
    root = tmp_path / "sweep"
    settings = {"population": 2, "seed": 0}
    _claim(root, settings)
    meta = json.loads((root / SWEEP_FILE).read_text())
    (root / SWEEP_FILE).write_text(json.dumps({**meta, "code_hash": "0123456789ab"}))
    with pytest.raises(ValueError, match="made by code_hash 0123456789ab"):
        _claim(root, settings)
    _claim(root, {**settings, "population": 3})
    assert (tmp_path / "sweep.stale-0").is_dir()
    assert json.loads((root / SWEEP_FILE).read_text())["settings"]["population"] == 3


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--search", "pbt", "--trials", "3"], "--trials"),
        (["--population", "3"], "--population"),
        (
            ["--search", "tpe", "--member-steps", "10", "--interval-steps", "5"],
            "--member-steps, --interval-steps",
        ),
    ],
)
def test_a_flag_of_the_other_search_is_refused(tmp_path, capsys, argv, flag):
    assert main(["experiment", "sweep", *argv, "--out", str(tmp_path / "o")]) == 2
    assert f"error: {flag}: not a flag of --search" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _cli(tmp_path: Path, *extra: str) -> list[str]:
    argv = ["experiment", "sweep", "--search", "pbt", "--seeds", "1", "--population", "2"]
    argv += [
        "--member-steps",
        "160",
        "--interval-steps",
        "80",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "out"),
    ]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--compare", str(tmp_path / "none.json")]
    return [*argv, "--set", "n_envs=2", "n_steps=20", "eval_episodes=2", *extra]


def test_cli_runs_a_pbt_sweep_end_to_end(tmp_path, capsys, ray_cluster):
    assert main(_cli(tmp_path)) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    (row,) = data["runs"]
    assert row["key"] == "hopper/hard/s0" and row["population"] == 2 and row["env_steps"] == 320
    assert row["settings"]["interval_steps"] == 80 and row["code_hash"] == data["code_hash"]
    assert data["versions"]["mujoco"] and row["pbt"]["ray"] and data["summary"][0]["n"] == 1
    # With two members, the worse one exploits the better at the one sync point (80 steps each).
    assert row["exploits"] == 1
    members = row["members"]
    for m in members:
        assert [r[0] for r in m["curve"]] == [40, 80, 120, 160]
        assert all(-1.0 <= v <= 1.0 for i in m["intervals"] for v in i["weights"].values())
    (clone,) = [m for m in members if m["exploits"]]
    (ex,) = clone["exploits"]
    donor = members[ex["donor"]]
    assert ex["env_steps"] == 80 and ex["donor"] != clone["member"]
    # The clone's first interval after the exploit starts from the donor's checkpoint at 80 steps.
    assert ex["state"] == next(i["end_state"] for i in donor["intervals"] if i["env_steps"] == 80)
    assert clone["intervals"][1]["weights"] != donor["intervals"][0]["weights"]  # explored
    table = (tmp_path / "out" / "table.md").read_text()
    assert "Ray Tune PBT" in table and "| hopper | hard | 2 | 320 |" in table
    # A second call finds the sweep finished and runs nothing.
    capsys.readouterr()
    assert main(_cli(tmp_path)) == 0
    assert "1 sweeps already finished, 0 to go" in capsys.readouterr().out


def _pointmass_args(tmp_path: Path, runs: str) -> dict:
    return {
        **_args(tmp_path, population=4, member_steps=1920, interval_steps=640),
        "env": POINTMASS,
        "level": None,
        "runs_dir": str(tmp_path / runs),
        "overrides": {"n_envs": 8, "n_steps": 40, "eval_episodes": 8},
    }


def test_two_runs_of_one_sweep_give_identical_rows(tmp_path, ray_cluster):
    """Four members on two CPUs (Ray time-multiplexes them), three intervals: the same rows twice."""
    from morse.benchmarks.pbt import run_pbt_sweep

    a = run_pbt_sweep(_pointmass_args(tmp_path, "a"), 3)
    b = run_pbt_sweep(_pointmass_args(tmp_path, "b"), 3)
    assert a["exploits"] == 2  # one per sync point
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_to_the_uninterrupted_row(tmp_path, ray_cluster):
    """Ctrl-C after the first interval; the same command again restores the Tune experiment and ends where
    an uninterrupted sweep ends."""
    argv = _cli(tmp_path / "cut")
    argv[argv.index("--member-steps") + 1] = "400"  # five intervals: the signal comes before the end
    code = f"import sys\nfrom morse.cli import main\nsys.exit(main({argv!r}))"
    reports = tmp_path / "cut" / "runs" / "hopper_hard_s0" / "reports.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if reports.is_file() and len(reports.read_text().splitlines()) >= 2:
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=120) == 130  # interrupted: Tune saved its state, no row written
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (tmp_path / "cut" / "out" / "results.json").exists()
    assert main(argv) == 0
    whole = _cli(tmp_path / "whole")
    whole[whole.index("--member-steps") + 1] = "400"
    assert main(whole) == 0
    (cut,) = json.loads((tmp_path / "cut" / "out" / "results.json").read_text())["runs"]
    (row,) = json.loads((tmp_path / "whole" / "out" / "results.json").read_text())["runs"]
    assert [r[0] for r in cut["members"][0]["curve"]] == list(range(40, 401, 40))  # every epoch once
    provenance = ("command", "commit", "code_hash")
    assert {k: v for k, v in cut.items() if k not in provenance} == {
        k: v for k, v in row.items() if k not in provenance
    }


def test_the_report_pairs_every_method_with_morse_at_the_sweeps_budget():
    from morse.benchmarks.pbt_report import LABEL, paired_sections

    def run(method, seed, steps, success, hit):
        return {"env": "hopper", "level": "hard", "method": method, "seed": seed, "env_steps": steps,
                "success_rate": success, "curve": [[hit, 0.9], [steps, 1.0]]}  # fmt: skip

    pbt = [{**run(LABEL, s, 2_031_616, 0.5, 900_000), "members": []} for s in (0, 1)]
    tpe = {
        "key": "hopper/hard/s0", "env": "hopper", "level": "hard", "seed": 0, "best_success": 1.0,
        "cumulative_env_steps": [1_000_000, 2_000_000],
        "trials": [{"curve": [[1_000_000, 0.1]]}, {"curve": [[500_000, 0.8], [1_000_000, 1.0]]}],
    }  # fmt: skip
    others = [run("MORSE", s, 2_015_232, 0.75, 300_000) for s in (0, 1)]
    others += [run("MORSE", 0, 1_015_808, 0.0, 100), tpe]  # another budget: left out
    lines = "\n".join(paired_sections(pbt, others, 0.8))
    assert "1.0M" not in lines
    # TPE's crossing on its cumulative steps: its second trial's 500k after the first's 1M.
    assert "| hopper | hard | Optuna TPE (constant weights), 2.0M steps | 1/1 | 1.50 |" in lines
    # PBT 0.90M vs MORSE 0.30M on both seeds; success MORSE - PBT = +0.25.
    assert (
        f"| hopper | hard | {LABEL}, 2.0M steps | 2/2 | 0.90 | [0.90, 0.90] | 0.90 0.90 | +0.600 |" in lines
    )
    assert f"| hopper | hard | {LABEL}, 2.0M steps | +0.250 | [+0.250, +0.250] | 2 | 2 / 0 / 0 |" in lines
