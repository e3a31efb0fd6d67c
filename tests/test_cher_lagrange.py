"""Tests of the Lagrange multiplier of CHER-L (gradient rule of Eq. 15 and PID rule)."""

import math

import pytest
import torch as th

from sb3_cher.cher.lagrange import LagrangeMultiplier


def test_sgd_rule_is_eq15_exactly():
    """With SGD, each update is lambda <- max(0, lambda + zeta (J_c - d))."""
    zeta = 0.05
    multiplier = LagrangeMultiplier(initial_value=0.2, learning_rate=zeta, optimizer_class=th.optim.SGD)
    expected = 0.2
    for signal in [3.0, 2.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0]:
        expected = max(0.0, expected + zeta * (signal - 1.0))
        assert multiplier.update(signal, cost_limit=1.0) == pytest.approx(expected, abs=1e-6)
    assert int(multiplier.n_updates) == 10


@pytest.mark.parametrize("rule", ["gradient", "pid"])
def test_multiplier_rises_while_violated_and_falls_once_met(rule):
    multiplier = LagrangeMultiplier(initial_value=0.0, rule=rule, learning_rate=0.05)
    values = [multiplier.update(5.0, cost_limit=2.0) for _ in range(30)]  # constraint violated
    assert values[-1] > 0.5
    assert all(later >= earlier - 1e-7 for earlier, later in zip(values, values[1:]))
    peak = values[-1]
    values = [multiplier.update(0.0, cost_limit=2.0) for _ in range(300)]  # constraint met
    assert values[-1] < 0.1 * peak
    assert min(values) >= 0.0


@pytest.mark.parametrize("rule", ["gradient", "pid"])
def test_upper_bound_is_respected(rule):
    multiplier = LagrangeMultiplier(initial_value=0.0, upper_bound=0.3, rule=rule, learning_rate=0.5)
    for _ in range(50):
        multiplier.update(100.0, cost_limit=0.0)
    assert multiplier.value == pytest.approx(0.3)


def test_pid_starts_from_initial_value_and_derivative_reacts_to_increase():
    multiplier = LagrangeMultiplier(initial_value=0.5, rule="pid", pid_kp=0.0, pid_ki=0.1, pid_kd=0.0)
    # zero error keeps the integral, hence the value
    assert multiplier.update(1.0, cost_limit=1.0) == pytest.approx(0.5)
    derivative_only = LagrangeMultiplier(rule="pid", pid_kp=0.0, pid_ki=0.0, pid_kd=1.0, pid_ema_alpha=0.0)
    derivative_only.update(1.0, cost_limit=5.0)
    assert derivative_only.update(3.0, cost_limit=5.0) == pytest.approx(2.0)  # cost rose by 2
    assert derivative_only.update(2.0, cost_limit=5.0) == pytest.approx(0.0)  # falls: no D term


def test_state_dict_round_trip():
    source = LagrangeMultiplier(initial_value=0.1, rule="pid")
    for signal in [3.0, 4.0, 1.0]:
        source.update(signal, cost_limit=2.0)
    target = LagrangeMultiplier(initial_value=0.1, rule="pid")
    target.load_state_dict(source.state_dict())
    assert target.value == source.value
    assert float(target.pid_integral) == float(source.pid_integral)
    assert source.update(2.5, 2.0) == target.update(2.5, 2.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(rule="newton"),
        dict(initial_value=-1.0),
        dict(initial_value=math.inf),
        dict(initial_value=1.0, upper_bound=0.5),
        dict(learning_rate=0.0),
        dict(pid_kp=-1.0),
        dict(pid_ema_alpha=1.0),
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        LagrangeMultiplier(**kwargs)


def test_non_finite_signal_raises():
    with pytest.raises(ValueError, match="not finite"):
        LagrangeMultiplier().update(float("nan"), 1.0)
