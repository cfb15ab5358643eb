"""TIRL-Place-v0: put a held box on a target inside a bin, going forward first and then down."""
from __future__ import annotations

from tirl_envs import robot
from tirl_envs.envs.base import TIRLEnv
from tirl_envs.tasks import place_task


class PlaceEnv(TIRLEnv):
    """
    ## Description
    A Kuka iiwa 7-DoF arm (``kuka_iiwa/model.urdf``, PyBullet, 240 Hz physics) holds a 4 x 4 x 8 cm box
    by a force-bounded grasp and must set it down on a target on the floor of a bin in front of it.
    The bin's near wall (top at z = 0.18 m, floor at z = 0.10 m) lies between the start and the target,
    so only the demonstrated strategy works: move **forward first** at the start height until above the
    target, **then down**. A straight move at the target catches the wall's top edge; the grasp slips and
    the box drops. The bin moves with ``goal_offset``.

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

    ## Rewards
    Dense: ``-distance``, the mean Euclidean distance (m) between achieved and desired keypoints.
    ``compute_reward(achieved_goal, desired_goal, info)`` is vectorised.

    ## Starting State
    ``robot.START_Q``: flange pointing down at (0.45, 0, 0.40) m, the box hanging below it. Deterministic.

    ## Episode End
    Never terminates; truncates after ``horizon = round(duration * control_hz)`` steps.
    ``info["is_success"]``: the grasp is intact and ``distance < 0.02`` m. ``info`` also has ``distance``,
    ``grasp_intact``, ``tilt`` (rad), ``phase``, ``horizon``, ``keypoints``, ``joint_positions`` and
    ``joint_velocities`` at every step.

    ## Arguments
    ``gym.make("TIRL-Place-v0", duration=4.0, goal_offset=(0, 0), control_hz=5.0, render_mode=None)``;
    ``duration`` in [1, 10] s, ``|goal_offset| <= 0.08`` m, ``240 / control_hz`` a whole number.
    ``reset(options={"duration": ..., "goal_offset": ...})`` overrides them for one episode.

    ## Version History
    * v0: initial version.
    """

    def __init__(self, *, duration: float = 4.0, goal_offset=(0.0, 0.0), control_hz: float = robot.CONTROL_HZ,
                 compliant: bool = True, render_mode: str | None = None) -> None:
        super().__init__(place_task(), duration=duration, goal_offset=goal_offset, control_hz=control_hz,
                         compliant=compliant, render_mode=render_mode)
