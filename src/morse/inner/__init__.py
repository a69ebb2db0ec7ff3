"""Inner RL learners (REINFORCE; PPO with a K-head critic), rollout storage and the env runner."""
