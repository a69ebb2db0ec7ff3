"""What the user declares: tasks (env + heuristic terms + success criterion) and the task registry."""

from morse.tasks.registry import make_task, register, registered
from morse.tasks.task import Episode, Task, TaskError

__all__ = ["Episode", "Task", "TaskError", "make_task", "register", "registered"]
