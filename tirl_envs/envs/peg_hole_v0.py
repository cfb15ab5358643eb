"""TIRL-PegHole-v0: tirl 1.0's PegHole, kept registered so its results and checkpoints can be rerun."""

from __future__ import annotations

from tirl_envs.envs.peg_hole import PegHoleEnv


class PegHoleV0Env(PegHoleEnv):
    """TIRL-PegHole-v0 (tirl 1.0.0). Everything as ``TIRL-PegHole-v1`` (``tirl_envs/envs/peg_hole.py``: spaces,
    physics, rewards, tasks, expert, bit for bit) except one rule: ``info["is_success"]`` is the insertion test
    alone (tip 3 cm deep in the hole, tilt <= 0.15 rad) and ignores the grasp, so a peg that slipped out of the
    grasp and fell into the hole counts. The rewards' success and ``compute_reward`` need the grasp in both.
    New work should use v1; tirl 1.1's boards run v1, and Gymnasium warns on ``gym.make`` of this id.

    ## Version History
    * v1 (tirl 1.1.0) replaced this id: ``info["is_success"]`` needs the grasp held.
    * v0 (tirl 1.0.0, the first release): this env. Its full card and development history are v1's.
      Any change that can move a result bumps the id (Gymnasium's rule).
    """

    success_needs_grasp = False
