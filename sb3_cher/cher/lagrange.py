"""Lagrange multiplier of CHER-L: projected gradient ascent or PID control.

The multiplier :math:`\\lambda_l \\ge 0` of the Lagrangian relaxation (Eq. 13 of the CHER paper)
grows while the constraint is violated and shrinks once it is met. Two update rules:

- gradient (``"qc"`` and ``"episodic"`` signals): projected gradient ascent on
  :math:`L(\\lambda) = \\lambda (J_c - d)` (Eq. 15),
  :math:`\\lambda \\leftarrow \\mathrm{clip}(\\lambda + \\zeta (J_c - d), 0, \\lambda_{max})`, where the
  step is taken by a torch optimiser (plain SGD is Eq. 15 exactly; Adam, as in OmniSafe, makes
  the step size independent of the scale of the cost);
- PID (Stooke, Achiam and Abbeel 2020, "Responsive Safety in RL by PID Lagrangian Methods"):
  :math:`\\lambda = \\max(0, K_p e + K_i I + K_d \\max(0, \\bar J_c - \\bar J_c^{prev}))` with
  :math:`e = \\bar J_c - d`, the integral :math:`I \\leftarrow \\max(0, I + e)` and
  exponential moving averages :math:`\\bar J_c` of the cost signal for the P and D terms;
  the derivative term damps the oscillation of a pure integral (= gradient) multiplier.
"""

from __future__ import annotations

import math

import torch as th
from torch import nn

UPDATE_RULES = ("gradient", "pid")


class LagrangeMultiplier(nn.Module):
    """A non-negative Lagrange multiplier with its update rule and state as a ``torch.nn.Module``.

    Its ``state_dict`` holds the multiplier and the PID state; the optimiser of the gradient rule
    is ``self.optimizer`` (saved separately, like the actor's optimiser).

    :param initial_value: :math:`\\lambda` at the start (>= 0)
    :param upper_bound: largest value of :math:`\\lambda` (``None``: no bound)
    :param rule: ``"gradient"`` (projected gradient ascent) or ``"pid"``
    :param learning_rate: step size :math:`\\zeta` of the gradient rule
    :param optimizer_class: optimiser of the gradient rule (Adam by default; SGD gives Eq. 15 exactly)
    :param pid_kp: proportional gain :math:`K_p` of the PID rule
    :param pid_ki: integral gain :math:`K_i` of the PID rule
    :param pid_kd: derivative gain :math:`K_d` of the PID rule
    :param pid_ema_alpha: smoothing of the cost signal for the P and D terms (0: no smoothing)
    """

    value_param: nn.Parameter
    pid_integral: th.Tensor
    pid_smoothed: th.Tensor
    pid_previous: th.Tensor
    n_updates: th.Tensor

    def __init__(
        self,
        initial_value: float = 0.0,
        upper_bound: float | None = None,
        rule: str = "gradient",
        learning_rate: float = 0.01,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        pid_kp: float = 0.1,
        pid_ki: float = 0.01,
        pid_kd: float = 0.01,
        pid_ema_alpha: float = 0.9,
    ) -> None:
        super().__init__()
        if rule not in UPDATE_RULES:
            raise ValueError(f"unknown Lagrange multiplier rule {rule!r}, expected one of {UPDATE_RULES}")
        if not math.isfinite(initial_value) or initial_value < 0:
            raise ValueError(f"the initial Lagrange multiplier must be finite and >= 0, got {initial_value}")
        if upper_bound is not None and not upper_bound > initial_value:
            raise ValueError(
                f"the Lagrange multiplier upper bound ({upper_bound}) must exceed its initial value "
                f"({initial_value})"
            )
        if not learning_rate > 0:
            raise ValueError(f"the Lagrange multiplier learning rate must be > 0, got {learning_rate}")
        for name, gain in (("pid_kp", pid_kp), ("pid_ki", pid_ki), ("pid_kd", pid_kd)):
            if gain < 0:
                raise ValueError(f"{name} must be >= 0, got {gain}")
        if not 0.0 <= pid_ema_alpha < 1.0:
            raise ValueError(f"pid_ema_alpha must be in [0, 1), got {pid_ema_alpha}")
        self.rule = rule
        self.upper_bound = upper_bound
        self.learning_rate = learning_rate
        self.pid_kp, self.pid_ki, self.pid_kd = pid_kp, pid_ki, pid_kd
        self.pid_ema_alpha = pid_ema_alpha
        self.value_param = nn.Parameter(th.tensor(float(initial_value)), requires_grad=rule == "gradient")
        self.register_buffer("pid_integral", th.tensor(0.0))
        self.register_buffer("pid_smoothed", th.tensor(float("nan")))
        self.register_buffer("pid_previous", th.tensor(float("nan")))
        self.register_buffer("n_updates", th.tensor(0, dtype=th.int64))
        self.optimizer = optimizer_class([self.value_param], lr=learning_rate)  # type: ignore[call-arg]
        if self.pid_ki > 0 and rule == "pid":
            # start the integral so that the initial value is reproduced while the error is zero
            self.pid_integral.fill_(initial_value / self.pid_ki)

    @property
    def value(self) -> float:
        """Current value of :math:`\\lambda` (>= 0)."""
        return float(self.value_param.detach())

    @th.no_grad()
    def update(self, cost_signal: float, cost_limit: float, weight: float = 1.0) -> float:
        """One update from a measured cost signal :math:`J_c` and its limit :math:`d`.

        :param cost_signal: the constraint's current estimate (mean :math:`Q_c` or mean episodic cost)
        :param cost_limit: the budget :math:`d` in the same units
        :param weight: how many updates this one stands for (> 0): the gradient rule's step is
            ``weight`` times the learning rate's, the PID integral adds ``weight`` times the error.
            A signal read from every ``n``-th episode only takes weight ``n`` to move the multiplier
            as fast per env step as one read from every episode
        :return: the new value of :math:`\\lambda`
        """
        if not (math.isfinite(weight) and weight > 0):
            raise ValueError(
                f"the weight of a Lagrange multiplier update must be finite and > 0, got {weight}"
            )
        if not math.isfinite(cost_signal):
            raise ValueError(
                f"the cost signal of the Lagrange multiplier update is not finite: {cost_signal}"
            )
        violation = float(cost_signal) - float(cost_limit)
        if self.rule == "gradient":
            # ascent on lambda * (J_c - d) = descent on its negative, whose gradient is -(J_c - d)
            self.value_param.grad = th.tensor(-violation, dtype=self.value_param.dtype)
            # a weighted step: Adam's step is about its learning rate whatever the gradient's scale,
            # so the weight scales the rate (for SGD the same as scaling the gradient)
            for group in self.optimizer.param_groups:
                group["lr"] = self.learning_rate * weight
            try:
                self.optimizer.step()
            finally:
                for group in self.optimizer.param_groups:
                    group["lr"] = self.learning_rate
            self.value_param.grad = None
        else:
            if math.isnan(float(self.pid_smoothed)):
                self.pid_smoothed.fill_(float(cost_signal))
            else:
                self.pid_smoothed.mul_(self.pid_ema_alpha).add_(
                    (1.0 - self.pid_ema_alpha) * float(cost_signal)
                )
            previous = float(self.pid_previous)
            smoothed = float(self.pid_smoothed)
            derivative = 0.0 if math.isnan(previous) else max(0.0, smoothed - previous)
            self.pid_integral.fill_(max(0.0, float(self.pid_integral) + weight * violation))
            value = (
                self.pid_kp * (smoothed - float(cost_limit))
                + self.pid_ki * float(self.pid_integral)
                + self.pid_kd * derivative
            )
            self.value_param.fill_(value)
            self.pid_previous.fill_(smoothed)
        self.value_param.clamp_(min=0.0, max=self.upper_bound)
        self.n_updates += 1
        return self.value
