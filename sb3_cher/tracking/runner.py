"""Run a tracking episode and measure it: the episode runner and its metrics (Theorem 1, error split).

:func:`run_tracking_episode` runs one episode of ``SpaceRobotDualArmTracking-v0`` with any controller
that has Stable-Baselines3's ``predict`` and records it as an :class:`EpisodeTrace` (errors against
the true targets, the goals sent, the tool tips, the tracker's counters); :func:`episode_metrics` turns
a trace into the Theorem 1 quantities and the split of the error by source. The demo
(``sb3_cher.demo``) and the tracking experiment (``sb3_cher.experiments.tracking``) both use them.

**Error sources.** With ``h`` the prediction horizon, the goal the policy receives at step ``t`` is
the prediction ``g_t`` of the target at ``t + h``; by the triangle inequality the tracking error at
``t + h`` is at most ``|g_t - p_{t+h}|`` (*prediction*) plus ``|tip_{t+h} - g_t|`` (*policy lag*).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from sb3_cher.controllers import CONTROLLERS as MODEL_BASED_CONTROLLERS
from sb3_cher.tracking.bounds import (
    convergence_time_bound,
    measured_convergence_time,
    prediction_error_bound,
    tracking_error_bound,
)
from sb3_cher.tracking.spinning_object import PAPER_SPIN_SPEEDS

#: The paper's spin speeds (rad/s, Fig. 5b).
PAPER_SPIN_RATES = PAPER_SPIN_SPEEDS  # one definition, in spinning_object.py
#: The tracking goal: mean ``e1 + e2`` after convergence at most this (m), for every seed (the sum over
#: both arms, not the per-arm success radius of the reach task, although both are 5 cm).
TRACKING_GOAL = 0.05
#: Time (s) excluded from ``eps_pg`` while the filters start up.
WARMUP_SECONDS = 1.0
#: The tracking episodes' controllers: the shipped CHER policy and the model-based ones of
#: :data:`sb3_cher.controllers.CONTROLLERS`.
CONTROLLERS = ("cher", *MODEL_BASED_CONTROLLERS)
#: The LiDAR of the tracking experiment and the demo: a field of view fitted to the satellite
#: (100 x 70 deg instead of the env's default 150 x 100) and 2000 rays, about 1.9 deg between rays
#: instead of 4.3. Chosen on the synthetic check of ``docs/modules/tracking.md`` (3 rad/s, none of the
#: evaluated seeds): 1.3-1.5 deg mean orientation error against 5-8 deg with the env's default grid.
TRACKING_LIDAR = {"horizontal_fov_deg": 100.0, "vertical_fov_deg": 70.0, "ray_budget": 2000}
#: The action scale the shipped policy was trained with (``SpaceRobotDualArm-v0``'s default): action
#: 1.0 commands this fraction of the joint speed limits.
REACH_ACTION_SCALE = 0.3
#: The action scale of the tracking experiment and the demo: faster joints than in training, so the
#: tips outrun a target on a 0.15 m circle at 3 rad/s (0.45 m/s). Chosen by the experiment's sweep on
#: its selection seeds (``docs/results/tracking.md``).
TRACKING_ACTION_SCALE = 0.45
#: The prediction horizon (steps) of the demo, chosen with :data:`TRACKING_ACTION_SCALE` by the same sweep.
TRACKING_HORIZON = 1
#: The tracker's counters an :class:`EpisodeTrace` keeps from the env's last ``info``.
TRACKER_COUNTERS = (
    "network_calls",
    "icp_estimates",
    "network_estimates",
    "rejected_estimates",
    "dropouts",
    "keyframes",
    "loop_closures",
    "reanchors",
    "keyframes_refused",
)
ENV_ID = "SpaceRobotDualArmTracking-v0"


class Policy(Protocol):
    """Anything with the Stable-Baselines3 ``predict`` interface."""

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, Any]: ...


@dataclass
class EpisodeTrace:
    """Per-step record of one tracking episode (``T`` steps after the reset)."""

    dt: float
    horizon: int
    spin_rate: float
    e1: np.ndarray  #: (T,) m, against the true targets
    e2: np.ndarray
    true_targets: np.ndarray  #: (T, 6)
    predicted_targets: np.ndarray  #: (T, 6), the desired goals (for step t + horizon)
    tips: np.ndarray  #: (T, 6) tool tips (achieved goals)
    orientation_error_deg: np.ndarray  #: (T,)
    estimate_failed: np.ndarray  #: (T,) bool
    spin_rate_estimate: float
    spin_axis_estimate: np.ndarray
    spin_axis_true: np.ndarray
    initial_tips: np.ndarray  #: (6,)
    initial_targets: np.ndarray  #: (6,)
    frames: list[np.ndarray] = field(default_factory=list)
    frame_steps: list[int] = field(default_factory=list)
    #: The tracker's counts at the end of the episode (``network_calls``, ``icp_estimates``,
    #: ``network_estimates``, ``rejected_estimates``, ``dropouts``, ``keyframes``, ``loop_closures``,
    #: ``reanchors``, ``keyframes_refused``).
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return (np.arange(len(self.e1)) + 1) * self.dt

    @property
    def error_sum(self) -> np.ndarray:
        return self.e1 + self.e2


def _per_arm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 2) distances per arm between two (T, 6) series."""
    return np.linalg.norm((a - b).reshape(len(a), 2, 3), axis=2)


def run_tracking_episode(
    env: gym.Env,
    policy: Policy,
    spin_rate: float,
    seed: int,
    steps: int | None = None,
    render_every: int = 0,
    camera: dict[str, float] | None = None,
) -> EpisodeTrace:
    """Run one tracking episode and record it.

    :param env: a ``SpaceRobotDualArmTracking-v0`` env (wrappers allowed).
    :param policy: a controller with SB3's ``predict``; called deterministically.
    :param spin_rate: signed spin rate (rad/s) of this episode; the axis is drawn by the env.
    :param seed: reset seed (axis tilt, phase, point clouds).
    :param steps: steps to run; default the env's episode length.
    :param render_every: keep ``env.render()`` every that many steps (0: none; needs ``rgb_array``).
    :param camera: ``distance``, ``yaw``, ``pitch`` (m, deg) of a camera aimed at the satellite's
        centre (or at ``target``, a world point, when given), instead of the env's default view.
    """
    unwrapped = env.unwrapped
    if not hasattr(unwrapped, "predictor"):
        raise TypeError(f"run_tracking_episode needs a {ENV_ID} env, got {type(unwrapped).__name__}")
    steps = int(unwrapped.max_episode_steps if steps is None else steps)
    if steps < 2:
        raise ValueError(f"steps must be at least 2, got {steps}")
    from sb3_cher.evaluation import rollout

    start: dict[str, np.ndarray] = {}
    rec: dict[str, list] = {k: [] for k in ("e1", "e2", "true", "pred", "tips", "orient", "failed")}
    frames, frame_steps = [], []

    def render() -> np.ndarray:
        image = env.render()  # also moves the target and prediction markers
        if camera is None:
            return image
        view = dict(camera)  # a "target" in it aims the camera elsewhere than the satellite's centre
        target = view.pop("target", unwrapped.object.center)
        return unwrapped.sim.render(target=tuple(target), **view)

    def on_reset(obs: Any, info: dict[str, Any]) -> None:
        start["tips"] = np.asarray(obs["achieved_goal"], dtype=np.float64).copy()
        start["targets"] = np.asarray(info["true_targets"], dtype=np.float64).copy()
        if render_every:
            frames.append(render())
            frame_steps.append(0)

    info: dict[str, Any] = {}
    episode = rollout(
        policy, env, seed, options={"spin_rate": float(spin_rate)}, max_steps=steps, on_reset=on_reset
    )
    for transition in episode:
        step, obs, info = transition.index, transition.obs, transition.info
        rec["e1"].append(info["e1"])
        rec["e2"].append(info["e2"])
        rec["true"].append(info["true_targets"])
        rec["pred"].append(info["predicted_targets"])
        rec["tips"].append(np.asarray(obs["achieved_goal"], dtype=np.float64))
        rec["orient"].append(info["orientation_error_deg"])
        rec["failed"].append(info["estimate_failed"])
        if render_every and (step + 1) % render_every == 0:
            frames.append(render())
            frame_steps.append(step + 1)
    if len(rec["e1"]) < steps:
        raise ValueError(f"the env ended the episode after {len(rec['e1'])} steps; ask for at most that many")
    initial_tips, initial_targets = start["tips"], start["targets"]
    return EpisodeTrace(
        dt=float(unwrapped.dt),
        horizon=int(unwrapped.prediction_horizon),
        spin_rate=float(spin_rate),
        e1=np.asarray(rec["e1"], dtype=np.float64),
        e2=np.asarray(rec["e2"], dtype=np.float64),
        true_targets=np.asarray(rec["true"], dtype=np.float64),
        predicted_targets=np.asarray(rec["pred"], dtype=np.float64),
        tips=np.asarray(rec["tips"], dtype=np.float64),
        orientation_error_deg=np.asarray(rec["orient"], dtype=np.float64),
        estimate_failed=np.asarray(rec["failed"], dtype=bool),
        spin_rate_estimate=float(info["spin_rate_estimate"]),
        spin_axis_estimate=np.asarray(info["spin_axis_estimate"], dtype=np.float64),
        spin_axis_true=np.asarray(info["spin_axis_true"], dtype=np.float64),
        initial_tips=initial_tips,
        initial_targets=initial_targets,
        frames=frames,
        frame_steps=frame_steps,
        counters={key: int(info[key]) for key in TRACKER_COUNTERS if key in info},
    )


def episode_metrics(trace: EpisodeTrace, success_threshold: float = 0.05) -> dict[str, float]:
    """Theorem 1 quantities and the error split by source for one episode (m and s).

    :param trace: a recorded episode.
    :param success_threshold: ``U_e`` per arm (the reaching policy's success radius, m).
    :return: ``eps_pg`` (sum over arms), ``bound``, ``T_B`` (measured: the error stays under the bound
        afterwards), ``T_B_theory`` (Eq. 22 from the tip and target speeds), ``mean_after`` (mean
        ``e1 + e2`` from ``T_B`` on, or over the second half when it never converges),
        ``prediction`` and ``policy_lag`` (means over the second half), ``orientation_deg``,
        ``late_trend`` (mean error of the last quarter minus that of the third quarter: a positive
        value is the paper's sign of divergence), ``failed_estimates``, and the spin filter's final
        ``axis_error_deg`` and ``rate_error_pct``.
    """
    h, dt, n = trace.horizon, trace.dt, len(trace.e1)
    if n <= h + 1:
        raise ValueError(f"the episode ({n} steps) must be longer than the horizon + 1 ({h + 1})")
    err = trace.error_sum
    # Goal issued at step t (for t + h) against the truth and the tip at t + h.
    pred_err = _per_arm(trace.predicted_targets[: n - h], trace.true_targets[h:])
    lag = _per_arm(trace.tips[h:], trace.predicted_targets[: n - h])
    start = min(int(round(WARMUP_SECONDS / dt)), n - h - 1)
    eps = sum(
        prediction_error_bound(
            trace.predicted_targets[start : n - h, 3 * i : 3 * i + 3],
            trace.true_targets[start + h :, 3 * i : 3 * i + 3],
            quantile=0.95,
        )
        for i in range(2)
    )
    bound = tracking_error_bound(2 * success_threshold, eps)
    t_b = measured_convergence_time(err, bound, dt)
    # Eq. 22 per arm with constant speeds: the top tip speed the controller reached in the episode
    # against the target's mean speed; the slower arm sets T_B. (The per-step series would integrate
    # the tip's speed after it caught up, when it only matches v.)
    tip_speed = np.max(_per_arm(trace.tips[1:], trace.tips[:-1]) / dt, axis=0)
    target_speed = np.mean(_per_arm(trace.true_targets[1:], trace.true_targets[:-1]) / dt, axis=0)
    initial = _per_arm(trace.initial_tips[None], trace.initial_targets[None])[0]
    t_b_theory = max(
        convergence_time_bound(float(initial[i]), float(tip_speed[i]), float(target_speed[i]))
        for i in range(2)
    )
    axis_true = trace.spin_axis_true / np.linalg.norm(trace.spin_axis_true)
    cos_axis = float(np.dot(trace.spin_axis_estimate, axis_true) / np.linalg.norm(trace.spin_axis_estimate))
    half = n // 2
    after = err[int(round(t_b / dt)) :] if np.isfinite(t_b) else err[half:]
    quarter = n // 4
    return {
        "eps_pg": float(eps),
        "bound": float(bound),
        "T_B": float(t_b),
        "T_B_theory": float(t_b_theory),
        "mean_after": float(np.mean(after)) if after.size else float("nan"),
        "mean_second_half": float(np.mean(err[half:])),
        "max_second_half": float(np.max(err[half:])),
        "prediction": float(pred_err[max(half - h, 0) :].sum(axis=1).mean()),
        "policy_lag": float(lag[max(half - h, 0) :].sum(axis=1).mean()),
        "orientation_deg": float(np.mean(trace.orientation_error_deg[half:])),
        "late_trend": float(np.mean(err[n - quarter :]) - np.mean(err[n - 2 * quarter : n - quarter])),
        "failed_estimates": float(np.sum(trace.estimate_failed)),
        # Of the spin filter at the last step (NaN if no estimate ever succeeded).
        "axis_error_deg": float(np.degrees(np.arccos(np.clip(cos_axis, -1.0, 1.0)))),
        "rate_error_pct": float(
            100 * abs(trace.spin_rate_estimate - abs(trace.spin_rate)) / abs(trace.spin_rate)
        ),
    }


def make_tracking_env(
    horizon: int,
    rotation_source: str,
    render: bool = False,
    action_scale: float = TRACKING_ACTION_SCALE,
    **kwargs: Any,
) -> gym.Env:
    """``SpaceRobotDualArmTracking-v0`` with the given prediction horizon, rotation source and action
    scale (default :data:`TRACKING_ACTION_SCALE`)."""
    import sb3_cher  # noqa: F401  (registers the env IDs)

    if render:
        kwargs["render_mode"] = "rgb_array"
    return gym.make(
        ENV_ID,
        prediction_horizon=horizon,
        rotation_source=rotation_source,
        action_scale=action_scale,
        **kwargs,
    )


def make_controller(name: str, env: gym.Env) -> Policy:
    """The shipped CHER policy (``"cher"``) or the model-based reference (``"jacobian"``) for ``env``."""
    if name == "cher":
        from sb3_cher.pretrained import load_pretrained

        return load_pretrained("cher-p", env=env, device="cpu")
    if name in MODEL_BASED_CONTROLLERS:
        return MODEL_BASED_CONTROLLERS[name](env)
    raise ValueError(f"unknown controller {name!r}; valid choices: {CONTROLLERS}")


__all__ = [
    "CONTROLLERS",
    "ENV_ID",
    "PAPER_SPIN_RATES",
    "REACH_ACTION_SCALE",
    "TRACKER_COUNTERS",
    "TRACKING_ACTION_SCALE",
    "TRACKING_HORIZON",
    "TRACKING_GOAL",
    "TRACKING_LIDAR",
    "EpisodeTrace",
    "Policy",
    "episode_metrics",
    "make_controller",
    "make_tracking_env",
    "run_tracking_episode",
]
