"""A residual policy space on top of a learned cost's plan: RL explores around the plan instead of from
scratch (ours; a lever the RL issue names).

``PlanResidual(env, cost)`` plans the episode with the cost at every reset (its duration and goal, as
``tirl_irl.plan``), and turns the agent's action a in [-1, 1]^7 into the joint delta that follows the plan
plus ``scale * max_delta * a``. With a = 0 the agent executes the plan exactly as ``PlanFollower`` does.
The reward and observation are the wrapped env's.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tirl_envs import robot, same_task
from tirl_envs.rollout import PlanFollower
from tirl_irl.costs import Cost


class PlanResidual(gym.Wrapper, gym.utils.RecordConstructorArgs):
    def __init__(self, env: gym.Env, cost: Cost, *, scale: float = 0.25, force: bool = False) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scale=scale)
        super().__init__(env)
        if not 0 < scale <= 1:
            raise ValueError(f"scale must be in (0, 1] (a fraction of the joint-speed limit), got {scale!r}")
        env_id = env.spec.id if env.spec is not None else None
        if not force and cost.env_id is not None and env_id is not None and not same_task(cost.env_id, env_id):
            raise ValueError(f"the cost was trained on {cost.env_id!r} but the env is {env_id!r}; pass force=True")
        self.cost, self.scale = cost, float(scale)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(robot.N_JOINTS,), dtype=np.float32)
        self._follower: PlanFollower | None = None

    def reset(self, **kwargs):
        from tirl_irl.plan import plan

        obs, info = self.env.reset(**kwargs)
        base = self.env.unwrapped
        joints = plan(
            self.cost,
            goal=base.desired_keypoints[None],
            duration=base.episode_duration,
            control_hz=base.control_hz,
            backend=base.backend,
        ).joint_positions[0]
        self._follower = PlanFollower(joints, base.max_delta, backend=base.backend)  # the env's own arm
        return obs, info

    @property
    def episode_plan(self) -> np.ndarray | None:
        """The joint plan (T+1, 7) of the running episode."""
        return None if self._follower is None else self._follower.plan.copy()

    def step(self, action):
        if self._follower is None:
            raise RuntimeError("step() called before reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (robot.N_JOINTS,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {robot.N_JOINTS} finite numbers in [-1, 1], got {action!r}")
        offset = self.scale * self.env.unwrapped.max_delta * np.clip(a, -1.0, 1.0)
        return self.env.step(self._follower.next_action(offset))
