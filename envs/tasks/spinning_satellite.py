"""Spinning-satellite task: where the satellite is, how each episode makes it spin, its moving goal.

As in panda-gym, the simulator, the robot and the task are separate: this task owns the ground truth of
``SpaceRobotDualArmTracking-v0``'s target motion (a :class:`~sb3_cher.tracking.SpinningObject`), and the
env keeps the scene (the satellite's body), the sensor and the reward.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_cher.common.so3 import plane_basis, validate_vector
from sb3_cher.envs.tasks.dual_arm_reach import DualArmReach
from sb3_cher.tracking.spinning_object import PAPER_TARGET_RADIUS, SpinningObject


class SpinningSatellite:
    """A failed satellite whose two grasp targets (one per arm) turn on circles about an unknown axis.

    **Placement.** The reaching policy only knows the goals its reach task samples (tool tips of random
    joint configurations around the nominal one). At construction ``workspace_samples`` such goals are
    drawn with a fixed seed and each arm's target circle is centred on that arm's mean goal: the
    satellite's centre is the midpoint of the two circle centres, its nominal spin axis the line through
    them, and the circles lie inside the region where goals were trained.

    **Each episode** (:meth:`reset`) tilts the axis by up to ``axis_tilt_deg`` in a random direction
    (uniform on the spherical cap), draws the spin direction, the spin rate (unless ``spin_rate`` is set)
    and the initial angle.

    :param reach: the reach task whose goal sampler places the circles (its robot is teleported while
        sampling and put back at ``reach.nominal_joint_angles``).
    :param dt: control period (s); it bounds the spin rate (see :meth:`check_spin_rate`).
    :param spin_rate: spin rate (rad/s, signed), or ``None`` to draw one each episode.
    :param spin_rate_range: range of drawn ``|spin_rate|`` (rad/s).
    :param axis_tilt_deg: largest tilt (deg) of an episode's spin axis from the nominal one.
    :param target_radius: radius of the target circles (m).
    :param workspace_samples: goals drawn to place the circles.
    """

    def __init__(
        self,
        reach: DualArmReach,
        dt: float,
        spin_rate: float | None = None,
        spin_rate_range: tuple[float, float] = (0.5, 2.5),
        axis_tilt_deg: float = 10.0,
        target_radius: float = PAPER_TARGET_RADIUS,
        workspace_samples: int = 256,
    ) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of s, got {dt!r}")
        self.dt = float(dt)
        low, high = (float(v) for v in spin_rate_range)
        if not (np.isfinite(low) and np.isfinite(high) and 0 <= low <= high):
            raise ValueError(f"spin_rate_range must be 0 <= low <= high, got {spin_rate_range}")
        self.spin_rate = None if spin_rate is None else self.check_spin_rate(spin_rate)
        if not (np.isfinite(axis_tilt_deg) and 0 <= axis_tilt_deg <= 90):
            raise ValueError(f"axis_tilt_deg must be in [0, 90], got {axis_tilt_deg}")
        if int(workspace_samples) != workspace_samples or workspace_samples < 1:
            raise ValueError(f"workspace_samples must be a positive integer, got {workspace_samples}")
        self.spin_rate_range = (low, high)
        self.axis_tilt = np.deg2rad(float(axis_tilt_deg))
        self.target_radius = float(target_radius)

        self.circle_centers = self._workspace_circle_centers(reach, int(workspace_samples))
        self.object_center = self.circle_centers.mean(axis=0)
        span = self.circle_centers[0] - self.circle_centers[1]
        self.nominal_axis = span / np.linalg.norm(span)
        self.target_axial_offset = 0.5 * float(np.linalg.norm(span))
        # Shape only (each episode sets the motion): also validates the radius against the plates.
        self.object: SpinningObject = self.make_object(self.nominal_axis, 1.0, 0.0)

    @staticmethod
    def _workspace_circle_centers(reach: DualArmReach, samples: int) -> np.ndarray:
        """Mean goal of each arm over ``samples`` goals of the reach task's own sampler (fixed seed)."""
        rng = np.random.default_rng(0)
        goals = np.array([reach.sample_goal(rng) for _ in range(samples)]).reshape(samples, 2, 3)
        reach.robot.set_joint_angles(reach.nominal_joint_angles)  # sampling teleported the robot
        return goals.mean(axis=0)

    def check_spin_rate(self, spin_rate: float) -> float:
        """``spin_rate`` as a float, or ``ValueError`` unless finite with ``|spin_rate| dt < pi / 4``.

        The bus is a cube: its views repeat every quarter turn, so a turn of more than pi/4 between two
        frames looks like a smaller turn the other way and cannot be told apart from it.
        """
        try:
            rate = float(spin_rate)
        except (TypeError, ValueError) as error:
            raise ValueError(f"spin_rate must be a number of rad/s, got {spin_rate!r}") from error
        if not np.isfinite(rate) or abs(rate) * self.dt >= np.pi / 4:
            raise ValueError(f"spin_rate must be finite with |spin_rate| * dt < pi/4, got {spin_rate}")
        return rate

    def make_object(self, axis: np.ndarray, spin_rate: float, initial_angle: float) -> SpinningObject:
        """The satellite at the nominal centre spinning at ``spin_rate`` about ``axis``."""
        return SpinningObject.satellite(
            center=self.object_center,
            axis=axis,
            spin_rate=spin_rate,
            target_axial_offset=self.target_axial_offset,
            radius=self.target_radius,
            initial_angle=initial_angle,
        )

    def draw_motion(
        self, np_random: np.random.Generator, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, float]:
        """An episode's spin axis (3,) and signed rate (rad/s): ``options["axis"]`` / ``["spin_rate"]``
        if given, else drawn (the rate first, then the axis, from ``np_random``)."""
        options = options or {}
        if "spin_rate" in options:
            rate = self.check_spin_rate(options["spin_rate"])
        elif self.spin_rate is not None:
            rate = self.spin_rate
        else:
            rate = np_random.uniform(*self.spin_rate_range) * np_random.choice([-1.0, 1.0])
        if "axis" in options:
            axis = validate_vector(options["axis"], "options['axis']")
            if np.linalg.norm(axis) < 1e-9:
                raise ValueError("options['axis'] must be a non-zero vector")
            axis = axis / np.linalg.norm(axis)
        else:
            # Uniform on the spherical cap of half-angle axis_tilt about the nominal axis.
            cos_tilt = np_random.uniform(np.cos(self.axis_tilt), 1.0)
            e1, e2 = plane_basis(self.nominal_axis)
            phi = np_random.uniform(0.0, 2 * np.pi)
            sin_tilt = np.sqrt(max(0.0, 1.0 - cos_tilt**2))
            axis = cos_tilt * self.nominal_axis + sin_tilt * (np.cos(phi) * e1 + np.sin(phi) * e2)
        return axis, float(rate)

    def reset(
        self, np_random: np.random.Generator, options: Mapping[str, Any] | None = None
    ) -> SpinningObject:
        """Start an episode: draw the motion (:meth:`draw_motion`) and the initial angle; return the object.

        :param options: optional ``"spin_rate"`` (rad/s, signed) and ``"axis"`` (3,) for this episode.
        """
        axis, rate = self.draw_motion(np_random, options)
        self.object = self.make_object(axis, rate, np_random.uniform(0.0, 2 * np.pi))
        return self.object

    def goal(self, t: float) -> np.ndarray:
        """(6,) true target positions at time ``t`` (s): the left arm's, then the right arm's (m)."""
        return self.object.target_positions(t).reshape(6)
