"""TIRL-Place-v0: put a held box on a target inside a bin, going forward first and then down."""

from __future__ import annotations

from tirl_envs import robot
from tirl_envs.envs.base import TIRLEnv
from tirl_envs.tasks import place_task


class PlaceEnv(TIRLEnv):
    """
        ## Description
        A Kuka iiwa 7-DoF arm (PyBullet or MuJoCo, see Backends; 240 Hz physics ticks) holds a 4 x 4 x 8 cm box
        by a force-bounded grasp and must set it down on a target on the floor of a bin in front of it.
        The bin's near wall (top at z = 0.22 m, floor at z = 0.10 m, inner face 6 cm behind the target) lies
        between the start and the target, so only the demonstrated strategy works: move **forward first** at the start height until above the
        target, **then down**. Both naive movers (``tirl_envs.naive``) catch the wall's top edge, the grasp slips
        and the box drops: on the 150 protocol tasks the Cartesian straight line and the joint-space straight line
        to the goal's IK solution fail on all 150 (PyBullet), while the expert succeeds on all 150 and ends
        on its target (< 0.01 mm) without the arm touching the wall. The bin moves with ``goal_offset``.

        ## Action Space
        ``Box(-max_delta, max_delta, (7,), float32)``: joint-position deltas (rad) added to the commanded
        joint targets, which are clamped to the URDF limits and tracked by position control.
        ``max_delta = 2.0 rad/s / control_hz`` (0.4 rad at 5 Hz); larger finite deltas are clipped.

        ## Observation Space
        A ``Dict`` in the goal-env convention (float32):

        | key | shape | content |
        |---|---|---|
        | ``observation`` | (21,) | joint positions (7, rad), joint velocities (7, rad/s), keypoints (6, m), phase t/T |
        | ``achieved_goal`` | (6,) | the held box's 2 axis keypoints (top, tip) in metres, world frame |
        | ``desired_goal`` | (6,) | those keypoints with the box upright on the target |
        | ``obstacle`` | (3,) | only with ``obstacle=True``: the post's top centre (m), see Obstacle |

        ## Rewards
        ``reward_type="dense"`` (default): ``-distance``, the mean Euclidean distance (m) between achieved and
        desired keypoints. ``"dense-grasp"``: ``-distance - 1 * (grasp lost) + 1 * success``. ``"sparse"``: 0 on
        success, else -1. ``"staged"``: a hand-designed reward that tells the agent the strategy
        (``tirl_envs.envs.base.staged_reward``): up to 0.5 for carrying the box to the waypoint above the target
        at the start height, 0.5-1 for lowering it once its tip is within 3 cm of the target horizontally (clear
        of the near wall), +1 on success, 0 while the grasp is lost. In a reward, success is ``distance < 0.02`` m on the given goals with the grasp
        intact, so it can be recomputed for relabelled goals (HER). ``compute_reward(achieved_goal,
        desired_goal, info)`` is vectorised (``info``: one dict or one per goal, with ``grasp_intact``) and
        equals the step reward exactly.

        ## Starting State
        ``robot.arm(backend).start_q``: flange pointing down at (0.45, 0, 0.40) m, the box hanging below it.
        Deterministic.

        ## Episode End
        Never terminates; truncates after ``horizon = round(duration * control_hz)`` steps.
        ``info["is_success"]``: the grasp is intact and ``distance < 0.02`` m. ``info`` also has ``distance``,
        ``grasp_intact``, ``tilt`` (rad), ``phase``, ``horizon``, ``keypoints``, ``joint_positions`` and
        ``joint_velocities`` at every step.

        ## Compliance
        ``compliant=True`` (default): a soft-fingered or compliant-wrist hold that yields at 5 N across the box's
        axis (and 0.2 N m on its rotation, the torque of 5 N at its end) and holds 15 N along it, as fingers
        gripping its sides do: a blocked object is pushed sideways or turned in the grasp instead of stopping the
        arm (``tirl_envs.backends.COMPLIANT``). ``compliant=False``: the stiff 30 N grasp of the first build,
        alike on every axis (30 N m on rotation). In both, an object is let go once an end of it has moved 3 cm
        from where the grasp holds it, by sliding or turning. The joint servo is PyBullet's position control (gain 0.1,
        300 N m) in both.

        ## Backends
        ``backend="pybullet"`` (default): the iiwa 14 of ``pybullet_data`` (``kuka_iiwa/model.urdf``), PyBullet's
        position control and a grasp of two constraints at the box's centre (a fixed one bounded by the grasp
        torque, a point-to-point one by the rest of the grasp force). ``backend="mujoco"`` (extra ``tirl[mujoco]``): the scene composed from robosuite 1.5.1's models (empty arena, its IIWA, an iiwa 7, and
        primitive boxes of the same geometry), driven through ``mujoco`` directly: joint position servos
        (kp 20000 N m/rad, critically damped, bounded by the iiwa's own torque limits) with gravity compensation,
        and a grasp of six servo joints through the box's centre bounded at the grasp force and torque, switched off
        past the same 3 cm slip; held-object/fixture friction is PyBullet's combined (product) coefficient
        (``tirl_envs.backends.mujoco_backend``). Same spaces, rewards, info keys and success
        rules; the start configuration is each arm's own (``robot.arm(backend).start_q``, the same flange pose).
        Measured on the 150 protocol tasks in MuJoCo: the expert 150/150, the Cartesian line 0/150 and the
        joint-space line 2/150. Renders headless
        through MuJoCo's EGL renderer (``MUJOCO_GL=osmesa`` to use OSMesa instead).

        ## Obstacle
        ``obstacle=True`` (the ``obstacle`` split of ``tirl_envs.splits``) adds a 2 x 2 cm post 0.295 m tall
        (``tirl_envs.obstacles``), just above the box's tip at the demos' carry height and below the arm as it reaches
        into the bin, ``obs["obstacle"]`` its top centre, and the reset option ``obstacle=(x, y)`` placing it
        (unplaced, it stands behind the base, ``obstacles.PARKED_XY``). ``info["obstacle_touched"]``: the arm or the box
        touched it at a physics tick since the reset; ``info["is_success"]`` then is False. The rewards' success
        (recomputed from goals, as HER needs) does not see the post. Without ``obstacle=True`` the env has no post,
        no such key and is as before, bit for bit.

        ## Arguments
        ``gym.make("TIRL-Place-v0", duration=4.0, goal_offset=(0, 0), control_hz=5.0, compliant=True,
        reward_type="dense", backend="pybullet", render_mode=None, obstacle=False)``; ``duration`` a real number in [1, 10] s, ``|goal_offset| <= 0.08`` m,
        ``240 / control_hz`` a whole number and ``round(duration * control_hz) >= 1``. Strings and bools are
        refused. ``reset(options={"duration": ..., "goal_offset": ...})`` overrides them for one episode, and
        ``start_q`` (7 joint angles within the limits) starts the arm elsewhere (``env.episode_start_q``; the
        ``start-poses`` split of ``tirl_envs.splits``); a refused reset changes nothing. ``copy``/``deepcopy``/``pickle`` give a new env with the same arguments and its own
        physics client (reset it). The physics client is freed by ``close()`` or, failing that, when the env is
        garbage-collected.

        ## Perturbations
        ``reset(options={"perturbations": [...]})`` (or ``tirl_envs.wrappers.Perturbed``) perturbs one episode;
        each is a dataclass of ``tirl_envs.perturbations`` (see there for parameters), drawn from the reset's seed
        and listed in ``env.unwrapped.perturbations``; both backends. They are drawn in the order given, so a set
    (whose order depends on ``PYTHONHASHSEED``) or a dict is refused. ``goal-shift``: the bin moves 1-3 cm at
        30-60% of the horizon, and ``desired_goal``, the reward and success follow it; a shift that would leave the
    8 cm workspace ends on its edge. ``push``: 8 N for 0.05 s on
        the held object (the grasp springs back below about 10 N and lets go above). ``speed-change``: at 40% the
        rest of the motion takes the pace of a 2 s motion: the horizon becomes the step it happened at plus the
        remaining share of the new duration's steps, ``info["phase"]`` runs on continuously to 1 at the new end,
        and the episode is truncated there (``end_time``). ``noise``: N(0, 0.01 rad) on every applied delta.
        ``latency``: each action acts one step late. ``mass-friction``: the held object's mass and friction
        times factors in [0.5, 2]. Model mismatch (the ``model-mismatch`` split): ``encoder-offset``: each
        encoder reads its joint 0.5-1.5 degrees off (commands and readings in the encoders' frame, the arm homed to
        read the start pose; the keypoints come from physics); ``link-length``: two or three of the links between
        joints 1 and 7 are 1-5 mm longer or shorter (PyBullet loads a changed URDF, MuJoCo moves the joints'
        bodies; the meshes stay); ``servo-lag``: the applied targets follow the
        commanded ones through a first-order lag of 50-150 ms, updated every physics tick. Without perturbations
        the env is as before, bit for bit (tested against the code of tirl 1.0's last commit).

        ## Measures
        ``env.unwrapped.peak_contact_force``: the largest normal force (N) between the held object and the
        fixtures at any physics tick since the reset (``tirl_envs.measures`` has the flange's jerk and the
        arrival time, computed from an episode's record).

        ## Wrappers
        ``gym.make`` returns the env itself, with no wrappers (registered with ``order_enforce=False,
        disable_env_checker=True``): the env refuses ``step()`` before ``reset()`` and after its horizon with
        ``gymnasium.error.ResetNeeded`` itself, and truncates itself at its horizon. So ``copy.copy(gym.make(id))`` is
        an independent env (a shallow copy of a Gymnasium wrapper shares the env inside it, and closing the copy
        closed the original), and SB3's ``check_env(gym.make(id))`` finds ``compute_reward``. The tests run
        Gymnasium's and SB3's full ``check_env`` on every id and backend. Passing ``disable_env_checker=False``
        to ``gym.make`` adds Gymnasium's ``PassiveEnvChecker``, which in gymnasium 1.4.0 breaks after a refused
        reset: its first ``reset`` sets its checked flag before calling the env, so when that reset raises, the next
        good reset is not recorded and the first ``step`` fails with ``TypeError: cannot unpack non-iterable
        NoneType``. This is upstream; the smallest reproduction needs no tirl::

            class Toy(gym.Env):
                observation_space = action_space = gym.spaces.Discrete(2)
                def reset(self, *, seed=None, options=None):
                    super().reset(seed=seed)
                    if options: raise ValueError("bad option")
                    return 0, {}
                def step(self, a): return 0, 0.0, False, False, {}
            env = gymnasium.wrappers.PassiveEnvChecker(Toy())
            try: env.reset(options={"bad": 1})
            except ValueError: pass
            env.reset(); env.step(0)  # TypeError inside env_data_reuse_passive_checker

        ## Version History
        * v0 (tirl 1.0.0, the first release): the env as described above. From 1.0 on, any change that can move
          a result (geometry, grasp, expert, reward, tasks) bumps the id to ``-v1`` (Gymnasium's rule), and the
          old id stays registered with its old behaviour where that is cheap.
          Since 1.1.0, ``gym.make`` adds no wrappers (see Wrappers); results do not move, so the id stays ``-v0``.

        During development (tirl 0.1-0.2) the id stayed ``-v0`` through these changes, each of which moved
        results; results made before 1.0 are therefore not comparable with 1.0's (see CHANGELOG.md):
        * 0.2.x: the compliant grasp yields at 0.2 N m on the box's rotation (was 5 N m), and lets go
          once an end of the box has moved 3 cm (it was its centre). The joint-space line succeeds on 2/150
          protocol tasks in MuJoCo (was 4); the expert and the other movers score as before.
        * 0.2.x: the compliant grasp holds 15 N along the box's axis (was 5 N, as across it). The joint-space
          line now fails on all 150 protocol tasks in PyBullet (was 145) and on 146 in MuJoCo (was 137).
        * 0.2.x: the near wall stands 1 cm further back (inner face 6 cm behind the target, was 5 cm).
          Before, the arm's wrist came to rest on the wall's top edge (about 700 N) at the end of every expert
          demo, so every demo ended 0.53 cm from its target and every learned cost learned that offset.
        * 0.2.x: ``backend`` (default ``"pybullet"``, unchanged) and ``backend="mujoco"``.
        * 0.2.x: ``reward_type="staged"``.
        * 0.2.x: ``reward_type`` (default ``"dense"``, the reward of earlier versions).
        * 0.2: the near wall is 4 cm higher (top at 0.22 m), so the joint-space straight line fails
          too (it cleared the 0.18 m wall on 90% of tasks); compliant 5 N grasp by default; the step reward is
          computed from the float32 observation, so it equals ``compute_reward`` exactly.
        * 0.1: initial version.
    """

    def __init__(
        self,
        *,
        duration: float = 4.0,
        goal_offset=(0.0, 0.0),
        control_hz: float = robot.CONTROL_HZ,
        compliant: bool = True,
        reward_type: str = "dense",
        backend: str = "pybullet",
        render_mode: str | None = None,
        obstacle: bool = False,
    ) -> None:
        super().__init__(
            place_task(),
            duration=duration,
            goal_offset=goal_offset,
            control_hz=control_hz,
            compliant=compliant,
            reward_type=reward_type,
            backend=backend,
            render_mode=render_mode,
            obstacle=obstacle,
        )
