"""Environments that ship with the library, each behind a task factory of :mod:`morse.tasks.registry`.

* ``cartpole_mo``, ``classic_control``: the multi-objective CartPole (paper Sec. 4) and 200-step classic
  control tasks (Gymnasium).
* ``mujoco_tasks``, ``batched_mujoco``, ``domain_randomization``: Hopper, Walker2d and HalfCheetah with the
  paper's terms and criteria (Gymnasium MuJoCo), stepped as a batch, and their randomised variants.
* ``quadcopter``: Isaac Lab's Quadcopter in torch (a VecEnv).
* ``go1``, ``go1_mjlab``, ``go1_tasks`` (with ``go1_model``, ``go1_terms``, ``go1_mjlab_terms``): the Unitree
  Go1 of mjlab in native MuJoCo with the paper's 2 or 9 Unitree-A1 terms, or mjlab's 13.
* ``yam``, ``yam_tasks`` (with ``yam_model``, ``yam_terms``): the paper's Reach and Lift rows on mjlab's YAM
  arm in native MuJoCo.
* ``mj_batch``, ``mjlab_assets``: what the native-MuJoCo robot envs share.
* ``isaac_settings``: the paper's App. A training defaults that the quadcopter, Go1 and YAM tasks share.
"""
