"""TIRL-PegHole-v1: insert a held round peg into a hole with 3 mm clearance per side."""

from __future__ import annotations

from tirl_envs import robot
from tirl_envs.envs.base import TIRLEnv
from tirl_envs.tasks import peg_hole_task


class PegHoleEnv(TIRLEnv):
    """TIRL-PegHole-v1.

    ## Description
    A Kuka iiwa 7-DoF arm (PyBullet or MuJoCo, see Backends; 240 Hz physics ticks) holds a round peg (2.4 cm across, 8 cm long) by a force-bounded
    grasp above a block (top at z = 0.12 m) with a 3 x 3 cm, 5 cm deep square hole built from primitive boxes.
    The hole is to the robot's right. The strategy: **move above the hole, then descend**. A smooth (mu 0.1)
    45-degree, 2 cm chamfer at the mouth meets the block top 1.5 mm inside the hole's edge, so no flat ledge
    is left at the rim. Both naive movers (``tirl_envs.naive``: the Cartesian and the joint-space straight
    line) land the peg on the block's top, where it jams, slips out of the grasp and falls; in PyBullet they
    fail on every protocol task, while the expert succeeds on all 150. The block moves with ``goal_offset``.

    ## Action Space
    ``Box(-max_delta, max_delta, (7,), float32)``: joint-position deltas (rad) added to the commanded joint
    targets, clamped to the URDF limits; ``max_delta = 2.0 rad/s / control_hz``. Larger finite deltas are clipped.

    ## Observation Space
    | key | shape | content |
    |---|---|---|
    | ``observation`` | (21,) | joint positions (7), joint velocities (7), keypoints (6, m), phase t/T |
    | ``achieved_goal`` | (6,) | the peg's 2 axis keypoints (top, tip), metres |
    | ``desired_goal`` | (6,) | those keypoints with the peg 4 cm deep in the hole, upright |

    ## Rewards
    ``reward_type="dense"`` (default): ``-distance``, the mean keypoint distance (m). ``"dense-grasp"``:
    ``-distance - 1 * (grasp lost) + 1 * success``. ``"sparse"``: 0 on success, else -1. ``"staged"``: the
    hand-designed strategy reward (``tirl_envs.envs.base.staged_reward``): up to 0.5 for carrying the peg to
    the waypoint above the hole at the start height, 0.5-1 for lowering it once its tip is within 1 cm of the
    hole's axis, +1 on success, 0 while the grasp is lost. In a reward,
    success is the insertion test on the given goals (tip within the hole around the desired tip's axis,
    3 cm deep, tilt <= 0.15 rad) *and* the grasp intact, as ``info["is_success"]``. ``compute_reward`` is vectorised (``info``: one dict or one per goal) and equals the step reward.

    ## Starting State
    ``robot.arm(backend).start_q`` (flange down at (0.45, 0, 0.40) m). Deterministic.

    ## Episode End
    Truncates after ``horizon = round(duration * control_hz)`` steps. ``info["is_success"]``: the grasp is
    intact, the peg's tip is inside the hole at least 3 cm below its rim (``insertion_depth``) and the peg is
    within 0.15 rad of upright (``tilt``); ``info["inserted"]`` is the last two alone. ``info`` also has
    ``distance``, ``grasp_intact``, ``phase``, ``horizon``, ``keypoints``, ``joint_positions`` and
    ``joint_velocities`` at every step.

    ## Compliance
    ``compliant=True`` (default): the grasp yields at 5 N across the peg's axis (a soft-fingered or
    compliant-wrist hold), holds 15 N along it, and yields at 0.2 N m on the peg's rotation (the torque of
    5 N at the peg's end). A peg that lands on the chamfer is pushed sideways in the grasp and slides into
    the hole instead of jamming: expert plans aimed 4, 8, 12, 16 and 20 mm off the axis in 8 directions
    succeed with the grasp held on 24/24 each (2, 4 and 6 s episodes). A peg that enters tilted is
    turned upright by the hole's walls: the expert path with the flange tilted 0.19 rad ends within 0.13 rad
    of upright, held (at 5 N m it stayed at 0.18 rad and failed). ``compliant=False``: the stiff 30 N grasp
    of the first build, where the arm keeps pushing until the grasp has slipped 3 cm and lets go:
    3/24 held at 4 mm and 0/24 from 8 mm on (most pegs drop in). In both, the grasp lets go once an end of the peg has moved
    3 cm from where the grasp holds it, by sliding or turning. A lower servo gain was tried as compliance
    and made insertion worse (in PyBullet it only adds tracking lag).

    ## Backends
    As for TIRL-Place-v0: ``backend="pybullet"`` (default) or ``"mujoco"`` (robosuite's models driven through
    ``mujoco``; extra ``tirl[mujoco]``), with the same spaces, rewards, info keys and success rules. Measured on
    the 150 protocol tasks in MuJoCo: the expert 150/150; the Cartesian line 2/150 and the joint line 8/150.
    Capture range of the compliant grasp in MuJoCo: 24, 23, 23, 24 and 24 of 24 held at 4, 8, 12, 16 and 20 mm (the
    same 8 directions and 3 durations).

    ## Arguments
    As for TIRL-Place-v0 (``backend`` too): ``duration`` in [1, 10] s, ``|goal_offset| <= 0.08`` m, ``control_hz`` dividing 240
    with at least one step per episode, ``compliant``, ``render_mode`` None or ``"rgb_array"``; reset options
    ``duration`` and ``goal_offset``.

    ## Perturbations
    As TIRL-Place-v0's card (``tirl_envs/envs/place.py``), with the hole's block moving in a goal shift:
    ``reset(options={"perturbations": [...]})`` or ``tirl_envs.wrappers.Perturbed``, the model mismatch
    (``encoder-offset``, ``link-length``, ``servo-lag``) and the ``start_q`` reset option too; both backends; without them the
    env is as before, bit for bit.

    ## Measures
    ``env.unwrapped.peak_contact_force``: the largest normal force (N) between the peg and the block, hole and
    chamfer at any physics tick since the reset: what a fragile part feels. The engines differ here: in MuJoCo
    the expert's peg touches the chamfer briefly at up to ~30 N on some tasks, in PyBullet it does not touch.

    ## Wrappers
    As TIRL-Place-v0's card (``tirl_envs/envs/place.py``): ``gym.make`` returns the env itself, which enforces
    reset-before-step with ``gymnasium.error.ResetNeeded``; ``copy.copy`` of it is an independent env.

    ## Version History
    * v1 (tirl 1.1.0): ``info["is_success"]`` requires the grasp held, as Place's success, the rewards'
      success and ``compute_reward`` always did; ``info["inserted"]`` is v0's test. Physics, spaces, rewards,
      tasks and the expert are unchanged, so trajectories are the same bit for bit; success rates that read
      ``is_success`` fall where a peg dropped into the hole. Every board of tirl 1.1 runs v1.
    * v0 (tirl 1.0.0, the first release): as v1, but ``info["is_success"]`` ignores the grasp: a peg that had
      slipped out of the grasp and fallen into the hole counted. Still registered (``TIRL-PegHole-v0``,
      ``tirl_envs/envs/peg_hole_v0.py``) so that 1.0's results and checkpoints can be rerun.
      From 1.0 on, any change that can move a result (geometry, grasp, expert, reward, tasks, success)
      bumps the id (Gymnasium's rule), and the old id stays registered with its old behaviour where cheap.

    During development (tirl 0.1-0.2) the id stayed ``-v0`` through these changes, each of which moved
    results; results made before 1.0 are therefore not comparable with 1.0's (see CHANGELOG.md):
    * 0.2.x: the compliant grasp yields at 0.2 N m on the peg's rotation (was 5 N m, the number of
      PyBullet's one bound for every row): learned plans that reached the depth tilted 0.19 rad kept that tilt
      and failed the 0.15 rad rule. The grasp lets go once an end of the peg has moved 3 cm (it was its
      centre). The expert and the naive movers score as before on the 150 protocol tasks in both backends.
    * 0.2.x: the peg is round (it was square), since its keypoints lie on its axis and a plan cannot
      see its turn about it: learned plans turned it ~30 degrees and it jammed in the square hole. The compliant
      grasp holds 15 N along the peg's axis (was 5 N, as across it): a peg that met two chamfer faces at once
      (any diagonal miss of 4 mm or more) slipped up the grasp and was let go before it could slide in.
    * 0.2.x: ``backend`` (default ``"pybullet"``, unchanged) and ``backend="mujoco"``.
    * 0.2.x: ``reward_type="staged"``.
    * 0.2.x: ``reward_type`` (default ``"dense"``, the reward of earlier versions).
    * 0.2: the chamfer meets the block top 1.5 mm inside the hole (a peg 3-4 mm off axis used to
      come to rest on a 0.1 mm ledge and tip over when let go); compliant 5 N grasp by default; step reward
      equals ``compute_reward`` exactly.
    * 0.1: initial version.
    """

    #: the success rule's one difference between the versions (v0: False)
    success_needs_grasp = True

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
    ) -> None:
        super().__init__(
            peg_hole_task(success_needs_grasp=self.success_needs_grasp),
            duration=duration,
            goal_offset=goal_offset,
            control_hz=control_hz,
            compliant=compliant,
            reward_type=reward_type,
            backend=backend,
            render_mode=render_mode,
        )
