"""What the user declares: tasks (env + heuristic terms + success criterion), the VecEnv contract a task's
own batched env implements, and the task registry."""

from morse.tasks.registry import make_task, register, registered
from morse.tasks.task import ENV_REWARD, Episode, Task, TaskError
from morse.tasks.vec_env import EpisodeSums, VecEnv, VecStep

__all__ = [
    "ENV_REWARD",
    "Episode",
    "EpisodeSums",
    "Task",
    "TaskError",
    "VecEnv",
    "VecStep",
    "make_task",
    "register",
    "registered",
]
