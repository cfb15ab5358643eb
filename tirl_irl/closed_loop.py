"""Closed loop: replan with the learned cost from what the env shows, and carry the phase on.

``Replanner(cost)`` is a policy (obs -> joint delta). Every ``every`` control steps it reads the problem
again and plans for it, as ``plan`` does:

* the goal the observation shows now (``desired_goal``: it follows a goal shift);
* the schedule the env runs now: after a speed change the phase goes from its value p then to 1 in the m
  steps left, the pace of a whole motion of m / (1 - p) steps, which is the horizon planned for.

With ``finish="goal-exact"`` (ours) every plan ends on the goal the observation shows
(``tirl_irl.goal_exact``). A plan depends on these two only, so an unchanged problem keeps its plan (``replan_times`` holds the wall
seconds of the plans actually made).

Each plan is a whole motion from the start pose, the one problem the cost was trained to solve (one inner
solve from zero actions; a warm start from the last plan would add inner steps to it); the controller takes
from it the joints at the phase of the next step and commands the delta from the *measured* joints to them,
so the arm is driven back onto the plan after noise or a push. Without perturbations every plan is the
open-loop plan and so is every target (tested). ``run_episode`` and ``protocol.execute`` call
``begin(env, obs, info)`` at reset. The held object's slip in the grasp is not modelled: the compliant
grasp either springs back or lets go (see ``tirl_envs.perturbations.Push``).
"""

from __future__ import annotations

import time

import numpy as np

from tirl_envs import same_task
from tirl_envs.envs.base import DURATION_RANGE, horizon_for
from tirl_envs.obstacles import observed_post
from tirl_irl.costs import Cost
from tirl_irl.goal_exact import check_finish
from tirl_irl.plan import plan, planning_settings
from tirl_irl.threads import DEFAULT_THREADS


class Replanner:
    def __init__(
        self,
        cost: Cost,
        *,
        every: int = 1,
        inner: str | None = None,
        force_inner: bool = False,
        threads: int = DEFAULT_THREADS,
        finish: str = "plain",
        model=None,
    ) -> None:
        """``model``: the dynamics model to plan with (``tirl_irl.dynamics``; default the known one), e.g. a
        calibrated arm's (``KinematicModel(calibration=...)``)."""
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ValueError(f"every (replan every K control steps) must be a whole number >= 1, got {every!r}")
        planning_settings(cost, inner=inner, force_inner=force_inner)  # refuse a bad rule before any episode
        self.cost, self.every, self.model = cost, every, model
        self._plan_kwargs = {
            "inner": inner,
            "force_inner": force_inner,
            "threads": threads,
            "finish": check_finish(finish),
        }
        self._env = None
        self.replan_times: list[float] = []

    def begin(self, env, obs, info) -> None:
        """Bind to the env of this episode and plan from its start; a cost of another env is refused."""
        env_id = getattr(getattr(env.unwrapped, "spec", None), "id", None)
        if self.cost.env_id is not None and env_id is not None and not same_task(env_id, self.cost.env_id):
            raise ValueError(f"this cost was trained on {self.cost.env_id!r}; replanning it on {env_id!r} is refused")
        self._env = env.unwrapped
        self._key = None
        self.replan_times = []
        self._replan(obs)

    def __call__(self, obs) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("Replanner.begin(env, obs, info) must run at reset (run_episode does it)")
        env = self._env
        q, _ = env.measured_state()
        t = env.elapsed_steps
        if t - self._planned_at >= self.every:
            self._replan(obs)
        target = self._joints_at(env.phase + (1.0 - env.phase) / (env.horizon - t))
        return np.clip(target - q, -env.max_delta, env.max_delta)

    # -- internals ---------------------------------------------------------------------------------
    def _replan(self, obs) -> None:
        env = self._env
        t, p = env.elapsed_steps, env.phase
        steps = int(round((env.horizon - t) / (1.0 - p))) if p < 1.0 else env.horizon  # the pace's whole motion
        # a pace outside the envs' durations (a 1 s change late in a 10 s motion) is planned at the nearest one:
        # the plan is read by phase, so its length only sets the pace it was planned for
        lo, hi = (horizon_for(d, env.control_hz) for d in DURATION_RANGE)
        steps = min(max(steps, lo), hi)
        goal = np.asarray(obs["desired_goal"], dtype=np.float64).reshape(-1, 3)
        post = observed_post(obs)
        key = (steps, goal.tobytes(), post)
        if key != self._key:  # a plan depends on the goal and the pace only: the same problem, the same plan
            t0 = time.perf_counter()
            self._joints = plan(
                self.cost,
                self.model,
                goal=goal[None],
                duration=steps / env.control_hz,
                control_hz=env.control_hz,
                backend=env.backend,
                obstacles=[post],
                **self._plan_kwargs,
            ).joint_positions[0]
            self._key = key
            self.replan_times.append(time.perf_counter() - t0)
        self._planned_at = t

    def _joints_at(self, phase: float) -> np.ndarray:
        """The plan's joints at ``phase`` in [0, 1] (linear between its points)."""
        x = min(max(phase, 0.0), 1.0) * (len(self._joints) - 1)
        i = min(int(np.floor(x + 1e-9)), len(self._joints) - 2)
        w = x - i
        return self._joints[i] if abs(w) < 1e-9 else (1.0 - w) * self._joints[i] + w * self._joints[i + 1]
