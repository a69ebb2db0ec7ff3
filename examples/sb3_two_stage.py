"""The paper's two-stage pipeline (App. "Applying MORSE to real-world robotic training") with SB3 in stage 2.

Stage 1: MORSE learns the reward weights of a task (a short run here).
Export:  ``morse export RUN_DIR --out weights.json`` writes them to a file.
Stage 2: SB3's PPO trains a fresh policy on ``morse.ShapedReward`` with those weights, as it would train on
         any Gymnasium env (in the paper, stage 2 is where domain randomisation is switched on).

Run:  python examples/sb3_two_stage.py            (needs: pip install 'morse-rl[sb3]'; about 1-2 min)

The default budgets are cut to finish in under two minutes; MORSE's own budget for cartpole-mo is 200k steps
(``morse train cartpole-mo``, the task's default) and stage 2 would train for at least as long
(``--stage1-steps 200000 --stage2-steps 200000``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import morse
from morse.cli import main as morse_cli


def success_rate(model, task: morse.Task, weights, episodes: int, seed: int) -> float:
    """Share of ``episodes`` fresh episodes the deterministic policy completes successfully."""
    env = morse.ShapedReward(task.make_env(), task, weights)
    wins = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins += bool(info["morse_success"])
    return wins / episodes


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="cartpole-mo", help="registered task name or file.py:function")
    p.add_argument("--stage1-steps", type=int, default=50_000, help="MORSE's env steps (real: 200k)")
    p.add_argument("--stage2-steps", type=int, default=50_000, help="SB3 PPO's env steps (real: >= 200k)")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sb3-two-stage", help="folder for the stage-1 run and weights")
    args = p.parse_args(argv)
    from stable_baselines3 import PPO  # the sb3 extra

    out = Path(args.out)
    task = morse.make_task(args.task)

    # Stage 1: MORSE finds the weights.
    result = morse.train(args.task, total_steps=args.stage1_steps, seed=args.seed, out=out / "stage1")
    print(f"stage 1: MORSE weights {result.weights} (success {result.success_rate:.2f})")

    # Export: the same as `morse export runs/sb3-two-stage/stage1 --out runs/sb3-two-stage/weights.json`.
    weights_file = out / "weights.json"
    morse_cli(["export", str(out / "stage1"), "--out", str(weights_file)])
    weights = morse.load_weights(weights_file, task)

    # Stage 2: a fresh policy, trained by SB3 on the shaped reward sum_k w_k * term_k (+ w_task on success).
    env = morse.ShapedReward(task.make_env(), task, weights)
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=64, seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.stage2_steps)
    rate = success_rate(model, task, weights, args.eval_episodes, seed=10_000 + args.seed)
    print(f"stage 2: SB3 PPO on ShapedReward, success {rate:.2f} over {args.eval_episodes} episodes")
    return {"stage1_success": result.success_rate, "stage2_success": rate}


if __name__ == "__main__":
    main()
