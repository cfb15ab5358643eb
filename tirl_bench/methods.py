"""The methods a benchmark cell runs, each behind one small interface: train on demos, then act on tasks.

A method is an object with
* ``needs_demos``: whether ``train`` reads the training demos (the naive movers do not);
* ``config()``: everything that determines its result (a JSON-able dict, part of the cell's hash);
* ``train(demos, seed) -> dict``: the training record (settings and facts of the run);
* ``act(env_id, tasks, env_kwargs, perturbations=(), controller=None) -> list[EpisodeResult]``: execute
  the tasks in physics, under ``tirl_envs.perturbations`` (task i's drawn from seed i);
* ``controllers``: the ways it can be run (``act``'s ``controller``): a learned cost open loop or replanning
  (``tirl_irl.closed_loop``), a movement primitive open loop or online (``tirl_irl.primitives``); the others
  have one, their own.
A learned cost also has ``save(directory)``, its ``train_loss``, and ``transfers``: it can be planned for
another backend or control rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tirl_irl.settings import TrainSettings


@dataclass
class LearnedCost:
    """A cost learned by bi-level IRL (``tirl_irl.fit``), planned by its inner rule, executed open loop."""

    cost_name: str
    settings: TrainSettings
    #: how its plans end: ``plain`` (the paper's) or ``goal-exact`` (ours, ``tirl_irl.goal_exact``)
    finish: str = "plain"
    transfers = True
    needs_demos = True
    controllers = ("open-loop", "replan")
    cost: object = field(default=None, repr=False)
    train_loss: list = field(default_factory=list, repr=False)
    #: wall seconds of ``act`` spent planning and in physics (the speed reports read them)
    timings: dict = field(default_factory=dict, repr=False)

    def config(self) -> dict:
        if self.finish == "plain":
            return {**self.training_config(), "finish": "plain"}
        from tirl_irl.goal_exact import DEFAULT_WEIGHTING

        return {**self.training_config(), "finish": self.finish, "weighting": DEFAULT_WEIGHTING}

    def training_config(self) -> dict:
        return {"method": "learned-cost", "cost": self.cost_name, "settings": self.settings.to_dict()}

    def train(self, demos, seed: int, cache=None) -> dict:
        """Fit the cost; with ``cache`` (a folder), reuse the training kept there, or keep this one there."""
        import json
        from pathlib import Path

        from tirl_envs.demos import atomic_write_bytes
        from tirl_irl import load_cost, save_cost
        from tirl_irl.fit import fit

        record = None if cache is None else Path(cache) / "training.json"
        if record is not None and record.is_file():
            try:
                kept = json.loads(record.read_text())
                self.cost, self.train_loss = load_cost(Path(cache) / "cost"), list(kept["train_loss"])
                return self.cost.training_info
            except (ValueError, KeyError, TypeError, OSError):
                pass  # a damaged cache is trained again
        self.cost, hist = fit(self.cost_name, demos, self.settings, seed=seed)
        self.train_loss = hist.train_loss
        if record is not None:
            save_cost(self.cost, Path(cache) / "cost")
            atomic_write_bytes(record, json.dumps({"train_loss": list(map(float, self.train_loss))}).encode())
        return self.cost.training_info

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_irl.evaluate import evaluate

        return evaluate(
            self.cost,
            env_id,
            tasks,
            env_kwargs=env_kwargs,
            timings=self.timings,
            controller=controller or "open-loop",
            perturbations=perturbations,
            finish=self.finish,
        )

    def save(self, directory) -> None:
        from tirl_irl import save_cost

        save_cost(self.cost, directory)


@dataclass
class BehaviourCloning:
    """The BC baseline (``tirl_irl.bc``): a closed-loop policy trained on the same demos."""

    settings: dict
    #: the post's pose in its input (``tirl_irl.bc.features``): the headroom preset's BC, for the obstacle split
    sees_obstacle: bool = False
    transfers = False
    needs_demos = True
    policy: object = field(default=None, repr=False)

    def config(self) -> dict:
        return {"method": "bc", "settings": self.settings, **({"sees_obstacle": True} if self.sees_obstacle else {})}

    def train(self, demos, seed: int) -> dict:
        from tirl_irl.bc import fit_bc

        self.policy = fit_bc(demos, settings=self.settings, seed=seed, sees_obstacle=self.sees_obstacle)
        return {"baseline": "bc", "settings": self.policy.settings, "train_loss": self.policy.train_loss}

    controllers = ("policy",)

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_irl.evaluate import execute_policies

        return execute_policies(
            env_id, tasks, self.policy.for_duration, env_kwargs=env_kwargs, perturbations=perturbations
        )


@dataclass
class MovementPrimitive:
    """A DMP (joint space or the held object's tip) or a ProMP fitted to the same demos
    (``tirl_irl.primitives``), with its settings chosen on the training demos by leave-one-demo-out.

    Controllers: ``open-loop`` (plan once, execute blind), ``online`` (the goal follows ``desired_goal``,
    a speed change changes the phase rate), ``online-feedback`` (online, acting from the measured joints as
    the replanner does) and ``online-stop`` (online with phase stopping, its gain set from the training demos'
    own tracking error: ``tirl_irl.primitives.phase_stop_gain_from_demos``)."""

    kind: str
    #: set the obstacle coupling's gain from the training demos (``primitives.OBSTACLE_RULE``): the headroom
    #: preset's, for the obstacle split; else the library's default
    avoids_obstacles: bool = False
    transfers = True
    needs_demos = True
    controllers = ("open-loop", "online", "online-feedback", "online-stop")
    primitive: object = field(default=None, repr=False)
    phase_stop_gain: float = field(default=0.0, repr=False)
    obstacle_gain: float = field(default=1000.0, repr=False)

    def config(self) -> dict:
        from tirl_irl import primitives

        return {
            "method": "primitive",
            "kind": self.kind,
            "rule": "leave-one-demo-out",
            "candidates": {k: list(v) for k, v in primitives.CANDIDATES.items()},
            "fixed": {k: v for k, v in primitives.PrimitiveSettings().to_dict().items() if k in ("int_dt", "combine")},
            "phase_stop": primitives.PHASE_STOP_RULE,
            **({"obstacle_gain": primitives.OBSTACLE_RULE} if self.avoids_obstacles else {}),
        }

    def train(self, demos, seed: int) -> dict:
        from tirl_irl import primitives

        settings, scores = primitives.select_settings(self.kind, demos)
        self.primitive = primitives.fit_primitive(self.kind, demos, settings)
        self.phase_stop_gain = primitives.phase_stop_gain_from_demos(self.kind, demos)
        if self.avoids_obstacles:
            self.obstacle_gain = primitives.obstacle_gain_from_demos(self.primitive, demos)
        return {
            **({"obstacle_gain": self.obstacle_gain} if self.avoids_obstacles else {}),
            "baseline": self.kind,
            "settings": self.primitive.settings.to_dict(),
            "settings_sha256": self.primitive.settings.digest(),
            "selection": scores,
            "phase_stop_gain": self.phase_stop_gain,
            "backend": self.primitive.backend,
        }

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_irl.primitives import execute_primitive

        return execute_primitive(
            self.primitive,
            env_id,
            tasks,
            env_kwargs=env_kwargs,
            perturbations=perturbations,
            controller=controller or "open-loop",
            phase_stop_gain=self.phase_stop_gain,
            obstacle_gain=self.obstacle_gain,
        )

    def save(self, directory) -> None:
        from tirl_irl.primitives import save_primitive

        save_primitive(self.primitive, directory, phase_stop_gain=self.phase_stop_gain)


@dataclass
class NaiveMover:
    """A straight move to the goal (``tirl_envs.naive``): the floor every learned method must beat."""

    mover: str
    transfers = False
    needs_demos = False
    controllers = ("open-loop",)

    def config(self) -> dict:
        return {"method": "naive", "mover": self.mover}

    def train(self, demos, seed: int) -> dict:
        return {}

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_envs.naive import naive_plan
        from tirl_envs.protocol import start_of
        from tirl_irl.evaluate import execute_plans

        backend = env_kwargs.get("backend", "pybullet")
        plans = [
            naive_plan(env_id, self.mover, t.duration, t.goal_offset, backend=backend, start_q=start_of(t, backend))
            for t in tasks
        ]
        return execute_plans(env_id, tasks, plans, env_kwargs=env_kwargs, perturbations=perturbations)


@dataclass
class Expert:
    """The scripted IK expert that made the demos (``tirl_envs.expert``), planned per task and executed open
    loop: the ceiling of the open-loop rows."""

    transfers = False
    needs_demos = False
    controllers = ("open-loop",)

    def config(self) -> dict:
        return {"method": "expert"}

    def train(self, demos, seed: int) -> dict:
        return {}

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_envs.expert import ExpertPolicy, expert_plan
        from tirl_irl.evaluate import execute_plans, execute_policies

        if any(t.start_offset is not None or t.perturbations or t.obstacle is not None for t in tasks):  # splits
            policy = ExpertPolicy(env_id)
            return execute_policies(env_id, tasks, lambda d: policy, env_kwargs=env_kwargs, perturbations=perturbations)
        hz, backend = env_kwargs.get("control_hz", 5.0), env_kwargs.get("backend", "pybullet")
        plans = [expert_plan(env_id, t.duration, t.goal_offset, control_hz=hz, backend=backend)[0] for t in tasks]
        return execute_plans(env_id, tasks, plans, env_kwargs=env_kwargs, perturbations=perturbations)
