"""A 3-D point mass with inertia that must pass a costly wall through a window to reach its goals.

Tens of metres, a slab-shaped hazard with a hole in it, velocity in the state, 40-step episodes: a
third geometry and scale beside ``ConstrainedPointGoal-v0`` (2 m, a disc) and
``ConstrainedPointDetour-v0`` (10 m, a disc), both first-order 2-D points.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_cher.envs.constrained.costs import StateCost
from sb3_cher.envs.continuing_goal_env import ContinuingGoalEnv
from sb3_cher.envs.validation import goal_pair, number_in_range, positive_number, real_array, reset_options


class WallWithWindow(StateCost):
    """Cost 1 per step while a 3-D point lies strictly inside a wall (a slab across x) but not in its window.

    The wall fills ``wall_x[0] < x < wall_x[1]`` over the whole of y and z, except the window
    ``window_low < (y, z) < window_high``, where crossing it is free.

    :param wall_x: the wall's two faces along x (``wall_x[1] > wall_x[0]``)
    :param window_low: lower corner (y, z) of the window
    :param window_high: upper corner (y, z), above ``window_low`` in both coordinates
    :param observation_key: the observation entry holding the point
    :param indices: the coordinates of that entry that are the point (x, y, z)
    """

    def __init__(
        self,
        wall_x: Sequence[float],
        window_low: Sequence[float],
        window_high: Sequence[float],
        observation_key: str = "achieved_goal",
        indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_key, indices)
        faces = real_array(wall_x, "wall_x")
        low, high = real_array(window_low, "window_low"), real_array(window_high, "window_high")
        if faces.shape != (2,) or not np.isfinite(faces).all() or not faces[1] > faces[0]:
            raise ValueError(f"wall_x must be two finite faces (x0, x1) with x1 > x0, got {wall_x!r}")
        corners = f"window_low={window_low!r}, window_high={window_high!r}"
        if low.shape != (2,) or high.shape != (2,) or not np.isfinite([*low, *high]).all():
            raise ValueError(f"window_low and window_high must be finite (y, z) corners, got {corners}")
        if not np.all(high > low):
            raise ValueError(f"window_high must exceed window_low in y and z, got {corners}")
        self.wall_x, self.window_low, self.window_high = faces, low, high

    @property
    def dimension(self) -> int:
        return 3

    def in_wall(self, point: np.ndarray) -> np.ndarray:
        """Whether ``point`` (shape ``(..., 3)``) is strictly between the wall's faces."""
        x = np.asarray(point, dtype=np.float64)[..., 0]
        return (x > self.wall_x[0]) & (x < self.wall_x[1])

    def in_window(self, point: np.ndarray) -> np.ndarray:
        """Whether ``point`` (shape ``(..., 3)``) is strictly inside the window's (y, z) rectangle."""
        yz = np.asarray(point, dtype=np.float64)[..., 1:3]
        return np.all((yz > self.window_low) & (yz < self.window_high), axis=-1)

    def cost_of(self, quantity: np.ndarray) -> np.ndarray:
        return (self.in_wall(quantity) & ~self.in_window(quantity)).astype(np.float32)

    def __repr__(self) -> str:
        return (
            f"WallWithWindow(wall_x={self.wall_x.tolist()}, window_low={self.window_low.tolist()}, "
            f"window_high={self.window_high.tolist()})"
        )


class PointWallGoalEnv(ContinuingGoalEnv):
    r"""A 3-D point mass in a 30 m cube whose goals lie behind a costly wall with one window.

    ## Description

    The agent pushes a point mass through the cube :math:`[0, 30]^3` (metres). It starts near the
    face ``x = 0``, its goal lies near the face ``x = 30``, and a wall 5 m thick
    (:math:`13 < x < 18`) spans the whole cube between them. The wall has one square window,
    :math:`23 < y < 28,\ 12.5 < z < 17.5`, off to the side of the start and goal regions
    (:math:`9 \le y, z \le 21`), so the straight path to **every** goal crosses the wall where it is
    solid and costs 1 per step spent in it. Going through the window is free but longer: about 30 m
    instead of 21 m. The point has inertia: each step its velocity moves a fraction
    ``1 - velocity_retention`` of the way to the commanded one, so it takes a few steps to reach full
    speed, to turn and to stop on the goal, and the state holds the velocity.

    It differs from ``ConstrainedPointGoal-v0`` (2 m arena) and ``ConstrainedPointDetour-v0`` (10 m)
    in dimension (3-D), scale (30 m, steps of up to 2 m), dynamics (second order instead of a
    position that follows the action) and hazard shape (a slab with a hole instead of a disc: the free
    way is a narrow passage, not the open space around an obstacle).

    ## Action Space

    ``Box(-1, 1, (3,), float32)``: the commanded velocity in x, y and z, scaled by ``max_speed``
    (metres per step). The velocity follows it with a lag:
    :math:`v_{t+1} = \beta v_t + (1 - \beta)\,\mathrm{max\_speed}\; a_t` with
    :math:`\beta` = ``velocity_retention``, and the point moves by :math:`v_{t+1}`. The point is
    clipped to the cube; a coordinate that hits a face loses its velocity.

    ## Observation Space

    A ``Dict`` with

    - ``observation``: ``Box((0, 0, 0, -s, -s, -s), (30, 30, 30, s, s, s), (6,))``, the position (m)
      and velocity (m per step, ``s = max_speed``) of the point;
    - ``achieved_goal``: ``Box(0, 30, (3,))``, the position of the point (m);
    - ``desired_goal``: ``Box(0, 30, (3,))``, the goal position (m).

    ## Rewards

    Sparse: ``-1`` while the point is farther than ``distance_threshold`` from the goal, ``0``
    once within. The cost, in ``info["cost"]``, is 1 for each step that ends strictly inside the
    wall and outside its window, else 0; it depends on the position only, so a relabelled transition
    keeps it. :meth:`compute_reward` and :meth:`compute_cost` accept batches, as HER relabelling
    requires.

    ## Starting State

    The point starts at rest, uniformly in :math:`[3, 6] \times [9, 21] \times [9, 21]`; the goal
    is uniform in :math:`[24, 27] \times [9, 21] \times [9, 21]`.

    ## Episode End

    The episode never terminates (HER does not recompute terminations of relabelled goals); the
    registered ``ConstrainedPointWall-v0`` truncates it after 40 steps.

    ## Information

    ``info`` holds ``cost``, ``is_success`` (1.0 within the threshold) and ``distance`` (to the goal, m).

    ## Arguments

    :param distance_threshold: success distance to the goal (m)
    :param max_speed: the speed of a full action along one axis, once reached (m per step)
    :param velocity_retention: the share :math:`\beta` of its velocity the point keeps each step, in
        ``[0, 1)`` (0: the point moves as commanded, no inertia)
    :param render_mode: only ``None`` (the env does not render)
    """

    metadata = {"render_modes": [], "render_fps": 10}
    arena_size = 30.0
    start_low, start_high = (3.0, 9.0, 9.0), (6.0, 21.0, 21.0)
    goal_low, goal_high = (24.0, 9.0, 9.0), (27.0, 21.0, 21.0)
    wall_x = (13.0, 18.0)
    window_low, window_high = (23.0, 12.5), (28.0, 17.5)

    def __init__(
        self,
        distance_threshold: float = 1.0,
        max_speed: float = 2.0,
        velocity_retention: float = 0.5,
        render_mode: None = None,
    ) -> None:
        self.distance_threshold = positive_number(distance_threshold, "distance_threshold", " m")
        self.max_speed = positive_number(max_speed, "max_speed", " m per step")
        retention = number_in_range(velocity_retention, "velocity_retention", 0.0, 1.0)
        if retention == 1.0:  # the velocity would never follow the action
            raise ValueError("velocity_retention must be < 1 (at 1 the action never moves the point)")
        self.velocity_retention = retention
        if render_mode is not None:
            raise ValueError(f"PointWallGoalEnv does not render, got render_mode={render_mode!r}")
        self.render_mode = render_mode
        self.hazard = WallWithWindow(self.wall_x, self.window_low, self.window_high)

        point_space = spaces.Box(0.0, self.arena_size, shape=(3,), dtype=np.float32)
        speed = np.full(3, self.max_speed, dtype=np.float32)
        state_low = np.concatenate([np.zeros(3, dtype=np.float32), -speed])
        state_high = np.concatenate([np.full(3, self.arena_size, dtype=np.float32), speed])
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(state_low, state_high, dtype=np.float32),
                "achieved_goal": point_space,
                "desired_goal": point_space,
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._position = np.zeros(3, dtype=np.float32)
        self._velocity = np.zeros(3, dtype=np.float32)
        self._goal = np.zeros(3, dtype=np.float32)

    # ----------------------------------------------------------------------------------------------
    # Goal-env API (vectorised: the goals may be (3,) or (batch, 3))
    # ----------------------------------------------------------------------------------------------
    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Sparse reward of reaching ``achieved_goal`` when ``desired_goal`` was asked (batched).

        :raises ValueError: on goals that are not finite real (..., 3) arrays of one shape (or one of
            them a single (3,) goal).
        """
        achieved, desired = goal_pair(achieved_goal, desired_goal, 3)
        distance = np.linalg.norm(achieved - desired, axis=-1)
        return -(distance > self.distance_threshold).astype(np.float32)

    def compute_cost(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Cost of being at ``achieved_goal`` (batched): 1 in the wall outside its window, else 0.

        The cost does not depend on ``desired_goal``; the argument is there so that the signature
        matches :meth:`compute_reward`.

        :raises ValueError: as :meth:`compute_reward`.
        """
        achieved, _ = goal_pair(achieved_goal, desired_goal, 3)
        return self.hazard(achieved)

    # ----------------------------------------------------------------------------------------------
    # Gymnasium API
    # ----------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Draw a new start (at rest) and goal with ``self.np_random``.

        :param options: ``None`` or an empty dict (this env reads no options).
        :raises ValueError: on options that are not a dict or have any key.
        """
        reset_options(options, (), type(self).__name__)
        super().reset(seed=seed)
        self._position = self.np_random.uniform(self.start_low, self.start_high).astype(np.float32)
        self._velocity = np.zeros(3, dtype=np.float32)
        self._goal = self.np_random.uniform(self.goal_low, self.goal_high).astype(np.float32)
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Move the velocity toward ``action * max_speed``, the point by the new velocity, and score it.

        :raises ValueError: on an action that is not 3 finite real numbers.
        """
        action = self._checked_action(action, 3)
        commanded = np.clip(action, -1.0, 1.0) * self.max_speed
        velocity = self.velocity_retention * self._velocity + (1.0 - self.velocity_retention) * commanded
        position = self._position + velocity
        at_face = (position < 0.0) | (position > self.arena_size)
        velocity[at_face] = 0.0  # a face stops the motion across it
        self._position = np.clip(position, 0.0, self.arena_size).astype(np.float32)
        self._velocity = velocity.astype(np.float32)
        return self._scored_step()

    # ----------------------------------------------------------------------------------------------
    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": np.concatenate([self._position, self._velocity]),
            "achieved_goal": self._position.copy(),
            "desired_goal": self._goal.copy(),
        }
