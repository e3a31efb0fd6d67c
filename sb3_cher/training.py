"""Training utilities usable from rl-zoo YAML files (``callback:`` entries)."""

from __future__ import annotations

import math

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import safe_mean

from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE

#: Model attribute holding the curriculum's current threshold (saved with the model).
CURRICULUM_ATTRIBUTE = "curriculum_distance_threshold"
#: Model attribute holding the exploration the curriculum scales, as it was before the first step
#: (``(random_exploration, noise std)``, saved with the model so that a resumed run scales the same base).
EXPLORATION_BASE_ATTRIBUTE = "curriculum_exploration_base"


class ThresholdCurriculumCallback(BaseCallback):
    """Tighten the reward's distance threshold as the policy gets good at the current one.

    A sparse reward at 0.05 m gives a policy no reason to end closer than about 0.03 m; a threshold
    of 0.015 m from the start is a much sparser signal to learn from. This curriculum starts at
    ``initial`` and multiplies the threshold by ``factor`` whenever the success rate of the last
    ``window`` training episodes reaches ``success_rate``, down to ``final``. It calls the env's
    ``set_distance_threshold`` on every sub-env, so hindsight relabelling (which recomputes rewards
    with the env's ``compute_reward``) uses the new threshold from then on.

    Use from a zoo YAML file::

        callback:
          - sb3_cher.training.ThresholdCurriculumCallback:
              initial: 0.05
              final: 0.015

    :param initial: first threshold (m); by default the env's success radius, 0.05 m.
    :param final: tightest threshold (m).
    :param factor: multiplicative step in (0, 1).
    :param success_rate: training success rate (over ``window`` episodes) that triggers a step.
    :param window: number of recent episodes the success rate is measured on; after a step the
        window is emptied so the rate is measured at the new threshold.
    :param exploration_exponent: if set, the model's exploration shrinks with the threshold: its
        ``random_exploration`` probability and its Gaussian action noise's std are those at the start
        times ``(threshold / initial) ** exploration_exponent``. Success is judged at the episode's last
        step, where a uniformly random action (CHER's default: on 30 % of the steps) can throw the hand
        out of a 15 mm ball the policy had reached; with 0.5 the dual arm's curriculum reached 0.015 m
        where it had stalled at 0.018 m (``docs/algorithms/cher.md``, "A 15-minute recipe").
        ``None``: exploration untouched.
    :param verbose: 1 prints each step.
    """

    def __init__(
        self,
        initial: float = SUCCESS_DISTANCE,
        final: float = 0.015,
        factor: float = 0.8,
        success_rate: float = 0.8,
        window: int = 50,
        exploration_exponent: float | None = None,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        if exploration_exponent is not None:
            _check_real("exploration_exponent", exploration_exponent)
            if exploration_exponent <= 0:
                raise ValueError(f"exploration_exponent must be > 0 or None, got {exploration_exponent!r}")
        self.exploration_exponent = None if exploration_exponent is None else float(exploration_exponent)
        for name, value in (("initial", initial), ("final", final), ("factor", factor)):
            _check_real(name, value)
        _check_real("success_rate", success_rate)
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
            raise TypeError(f"window must be an integer, got {type(window).__name__} {window!r}")
        if not 0 < final <= initial:
            raise ValueError(f"need 0 < final <= initial, got final={final!r}, initial={initial!r}")
        if not 0 < factor < 1:
            raise ValueError(f"factor must be in (0, 1), got {factor!r}")
        if not 0 < success_rate <= 1:
            raise ValueError(f"success_rate must be in (0, 1], got {success_rate!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        self.initial, self.final, self.factor = float(initial), float(final), float(factor)
        self.success_rate, self.window = float(success_rate), int(window)
        self.threshold = self.initial
        self._successes: list[float] = []

    def _on_training_start(self) -> None:
        # A run resumed from a checkpoint continues at the threshold it had reached: the threshold
        # is kept as a model attribute, which SB3 saves in the model file.
        saved = getattr(self.model, CURRICULUM_ATTRIBUTE, None)
        if saved is not None and self.final <= saved <= self.initial:
            self.threshold = float(saved)
        self._apply()

    def _apply(self) -> None:
        self.training_env.env_method("set_distance_threshold", self.threshold)
        setattr(self.model, CURRICULUM_ATTRIBUTE, self.threshold)
        if self.exploration_exponent is not None:
            self._scale_exploration()

    def _scale_exploration(self) -> None:
        """Set the model's random-action probability and noise std to their base times the scale."""
        noise = getattr(self.model, "action_noise", None)
        noises = getattr(noise, "noises", [noise] if noise is not None else [])
        if any(not hasattr(n, "_sigma") for n in noises):
            raise TypeError(
                "exploration_exponent scales Gaussian action noise (NormalActionNoise), got "
                f"{type(noise).__name__}"
            )
        base = getattr(self.model, EXPLORATION_BASE_ATTRIBUTE, None)
        if base is None:
            sigma = float(np.mean(noises[0]._sigma)) if noises else 0.0
            base = (float(getattr(self.model, "random_exploration", 0.0)), sigma)
            setattr(self.model, EXPLORATION_BASE_ATTRIBUTE, base)
        scale = (self.threshold / self.initial) ** self.exploration_exponent
        if hasattr(self.model, "random_exploration"):
            self.model.random_exploration = base[0] * scale
        for n in noises:
            n._sigma = np.full_like(n._sigma, base[1] * scale)
        self.logger.record("train/random_exploration", base[0] * scale)
        self.logger.record("train/noise_std", base[1] * scale)

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done and "is_success" in info:
                self._successes.append(float(info["is_success"]))
        self._successes = self._successes[-self.window :]
        if (
            self.threshold > self.final
            and len(self._successes) >= self.window
            and safe_mean(self._successes) >= self.success_rate
        ):
            self.threshold = max(self.final, self.threshold * self.factor)
            self._successes = []
            self._apply()
            if self.verbose:
                print(f"[curriculum] step {self.num_timesteps}: distance threshold -> {self.threshold:.4f} m")
        self.logger.record("train/distance_threshold", self.threshold)
        return True


def _check_real(name: str, value: object) -> None:
    """A finite real number (a YAML typo such as ``initial: fifty`` would fail later, unnamed)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
