"""How an RL agent is scored and which of its policies is kept: the true success, final distance and speed
error of the deterministic policy on held-out goals (``evaluate_agent``), and model selection on training
episodes (``BestPolicy``). Used by ``tirl_bench.rl``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tirl_envs import protocol


def scored_tasks(env_id: str, duration: float, goals: int, seed: int):
    """The tasks an agent of ``seed`` is scored on at ``duration``: ``goals`` goals of the protocol's 1 cm bin,
    drawn apart from the training seeds' (seed + 100)."""
    return protocol.test_tasks(env_id, seed=seed + 100, durations=[duration], bins_cm=[1.0], goals_per_bin=goals)


def evaluate_agent(
    env_id: str, model, durations, goals: int, seed: int, plan_cost=None, residual_scale: float = 0.25
) -> dict:
    """True success (and success with the grasp held), final distance (cm) and speed error (cm²) of the
    deterministic policy per duration (on top of ``plan_cost``'s plan for residual agents)."""
    from tirl_irl.residual import PlanResidual

    env = gym.make(env_id)
    if plan_cost is not None:
        env = PlanResidual(env, plan_cost, scale=residual_scale)
    out = {}
    try:
        for d in durations:
            tasks = scored_tasks(env_id, d, goals, seed)
            seen = np.array([d], dtype=np.float32)
            res = [
                protocol.execute(
                    env_id, t, env=env, policy=lambda o: model.predict({**o, "duration": seen}, deterministic=True)[0]
                )
                for t in tasks
            ]
            out[f"{d:.1f}"] = {
                "success_rate": float(np.mean([r.success for r in res])),
                "success_with_grasp_rate": float(np.mean([r.success and r.final_info["grasp_intact"] for r in res])),
                "final_distance_cm": 100 * float(np.mean([r.final_distance for r in res])),
                "speed_error_cm2": 1e4 * float(np.mean([r.speed_error for r in res])),
            }
    finally:
        env.close()
    return out


class BestPolicy:
    """Keeps a copy of the policy whenever its score on recent *training* episodes (the exploring policy)
    reaches a new best (ties go to the later policy). Model selection on training episodes only, like early
    stopping: SAC's success can collapse late (seed 1 of the full preset fell from 100% to 0% after 25k steps).

    An episode counts as a success when ``info["is_success"]`` holds *and* the grasp is intact (PegHole's
    ``is_success`` does not ask for the grasp, and a PegHole agent that drops the peg in the hole learned
    nothing we score). Episodes are grouped by commanded duration, each in the group of its nearest
    ``durations`` entry (episode duration = ``info["horizon"] / control_hz``); the score is the *lowest*
    group's success rate over that group's last ``window`` episodes, so a policy that fails fast episodes is
    not kept for its slow ones. ``durations=None``: one group."""

    def __init__(self, window: int, *, durations=None, control_hz: float | None = None):
        if window < 1:
            raise ValueError(f"window must be >= 1 episode, got {window}")
        if durations is not None and control_hz is None:
            raise ValueError("grouping by duration needs the env's control_hz")
        self.window, self.control_hz = window, control_hz
        self.durations = None if durations is None else np.asarray(sorted(durations), dtype=float)
        self.recent = {i: [] for i in range(1 if durations is None else len(self.durations))}
        self.best, self.best_step, self.state = -1.0, None, None

    def _group(self, info: dict) -> int:
        if self.durations is None:
            return 0
        return int(np.argmin(np.abs(self.durations - info["horizon"] / self.control_hz)))

    def update(self, policy, infos, dones, step: int) -> None:
        for info, done in zip(infos, dones):
            if not done:
                continue
            ok = bool(info.get("is_success", False)) and bool(info.get("grasp_intact", True))
            group = self._group(info)
            self.recent[group] = (self.recent[group] + [float(ok)])[-self.window :]
            if all(len(r) == self.window for r in self.recent.values()):
                score = min(float(np.mean(r)) for r in self.recent.values())
                if score >= self.best:
                    self.best, self.best_step = score, step
                    self.state = {k: v.detach().clone() for k, v in policy.state_dict().items()}

    def restore(self, policy) -> bool:
        if self.state is None:
            return False
        policy.load_state_dict(self.state)
        return True


class ZeroResidual:
    """The policy a = 0 of a residual agent: its cost's plan, executed as is."""

    def predict(self, obs, deterministic=True):
        from tirl_envs import robot

        return np.zeros(robot.N_JOINTS, dtype=np.float32), None
