"""The methods a benchmark cell runs, each behind one small interface: train on demos, then act on tasks.

A method is an object with
* ``needs_demos``: whether ``train`` reads the training demos (the naive movers do not);
* ``config()``: everything that determines its result (a JSON-able dict, part of the cell's hash);
* ``train(demos, seed) -> dict``: the training record (settings and facts of the run);
* ``act(env_id, tasks, env_kwargs, perturbations=(), controller=None) -> list[EpisodeResult]``: execute
  the tasks in physics, under ``tirl_envs.perturbations`` (task i's drawn from seed i);
* ``controllers``: the ways it can be run (``act``'s ``controller``): a learned cost open loop or replanning
  (``tirl_irl.closed_loop``); the others have one, their own.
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
    transfers = True
    needs_demos = True
    controllers = ("open-loop", "replan")
    cost: object = field(default=None, repr=False)
    train_loss: list = field(default_factory=list, repr=False)
    #: wall seconds of ``act`` spent planning and in physics (the speed reports read them)
    timings: dict = field(default_factory=dict, repr=False)

    def config(self) -> dict:
        return {"method": "learned-cost", "cost": self.cost_name, "settings": self.settings.to_dict()}

    def train(self, demos, seed: int) -> dict:
        from tirl_irl.fit import fit

        self.cost, hist = fit(self.cost_name, demos, self.settings, seed=seed)
        self.train_loss = hist.train_loss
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
        )

    def save(self, directory) -> None:
        from tirl_irl import save_cost

        save_cost(self.cost, directory)


@dataclass
class BehaviourCloning:
    """The BC baseline (``tirl_irl.bc``): a closed-loop policy trained on the same demos."""

    settings: dict
    transfers = False
    needs_demos = True
    policy: object = field(default=None, repr=False)

    def config(self) -> dict:
        return {"method": "bc", "settings": self.settings}

    def train(self, demos, seed: int) -> dict:
        from tirl_irl.bc import fit_bc

        self.policy = fit_bc(demos, settings=self.settings, seed=seed)
        return {"baseline": "bc", "settings": self.policy.settings, "train_loss": self.policy.train_loss}

    controllers = ("policy",)

    def act(self, env_id, tasks, env_kwargs, perturbations=(), controller=None):
        from tirl_irl.evaluate import execute_policies

        return execute_policies(
            env_id, tasks, self.policy.for_duration, env_kwargs=env_kwargs, perturbations=perturbations
        )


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
        from tirl_irl.evaluate import execute_plans

        backend = env_kwargs.get("backend", "pybullet")
        plans = [naive_plan(env_id, self.mover, t.duration, t.goal_offset, backend=backend) for t in tasks]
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
        from tirl_envs.expert import expert_plan
        from tirl_irl.evaluate import execute_plans

        hz, backend = env_kwargs.get("control_hz", 5.0), env_kwargs.get("backend", "pybullet")
        plans = [expert_plan(env_id, t.duration, t.goal_offset, control_hz=hz, backend=backend)[0] for t in tasks]
        return execute_plans(env_id, tasks, plans, env_kwargs=env_kwargs, perturbations=perturbations)
