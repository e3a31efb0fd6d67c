"""Theorem 1 of the paper (Eq. 22): error bound and convergence time of tracking a moving target.

If the end-effector can move faster than its target (``|dp_e/dt| >= v``) and the predicted target
is within ``eps_pg`` of the true one, then from an initial distance ``d_e`` the end-effector is
within ``U_e + eps_pg`` of the target after ``T_B``, the first time with

.. math::

    d_e \\le \\int_t^{T_B} (\\dot p_e - v)\\, dt ,

and ``T_B = inf`` when the end-effector never outruns the target (the paper's 2.5 rad/s case).
"""

from __future__ import annotations

import numpy as np


def tracking_error_bound(success_threshold: float, prediction_error: float) -> float:
    """The bound ``U_e + eps_pg`` of Eq. 22 on the distance after convergence (m)."""
    if success_threshold < 0 or prediction_error < 0:
        raise ValueError("success_threshold and prediction_error must be non-negative")
    return float(success_threshold + prediction_error)


def prediction_error_bound(predicted: np.ndarray, true: np.ndarray, quantile: float = 1.0) -> float:
    """``eps_pg``: the largest (or the ``quantile``-th) distance between predicted and true targets.

    :param predicted: (..., 3) predicted target positions.
    :param true: (..., 3) true positions at the same times.
    :param quantile: 1.0 for the maximum; e.g. 0.95 to ignore the first transient steps.
    """
    predicted = np.asarray(predicted, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if predicted.shape != true.shape or predicted.shape[-1] != 3:
        raise ValueError(
            f"predicted and true must have the same (..., 3) shape, got {predicted.shape}, {true.shape}"
        )
    if not 0 < quantile <= 1:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    return float(np.quantile(np.linalg.norm(predicted - true, axis=-1), quantile))


def convergence_time_bound(
    initial_error: float,
    end_effector_speed: float | np.ndarray,
    target_speed: float | np.ndarray,
    dt: float | None = None,
) -> float:
    """``T_B`` of Eq. 22: the first time the speed surplus has covered the initial error (s).

    :param initial_error: initial distance ``d_e`` between end-effector and target (m).
    :param end_effector_speed: end-effector speed (m/s), a constant or a per-step series.
    :param target_speed: target speed ``v`` (m/s), a constant or a per-step series.
    :param dt: step of the series (s); required when either speed is a series.
    :return: ``T_B`` in seconds from the start, ``inf`` if the end-effector never outruns the target.
    """
    if initial_error < 0:
        raise ValueError(f"initial_error must be non-negative, got {initial_error}")
    ee = np.asarray(end_effector_speed, dtype=np.float64)
    tgt = np.asarray(target_speed, dtype=np.float64)
    is_series = ee.ndim > 0 or tgt.ndim > 0
    if is_series and (dt is None or not dt > 0):
        raise ValueError("dt (> 0) is required when a speed is given as a series")
    if initial_error == 0:
        return 0.0
    if not is_series:
        surplus = float(ee - tgt)
        return initial_error / surplus if surplus > 0 else float("inf")
    surplus = np.broadcast_to(ee, np.broadcast_shapes(ee.shape, tgt.shape)) - tgt
    covered = np.cumsum(surplus) * dt
    # A relative tolerance, so that a surplus that covers d_e exactly is not lost to rounding.
    reached = np.flatnonzero(covered >= initial_error * (1 - 1e-9))
    return float((reached[0] + 1) * dt) if reached.size else float("inf")


def measured_convergence_time(errors: np.ndarray, threshold: float, dt: float) -> float:
    """Time after which the error stays at or below ``threshold`` until the end of the series (s).

    :param errors: per-step errors (e.g. ``e1 + e2``), shape (T,).
    :param threshold: bound to stay under (e.g. :func:`tracking_error_bound`).
    :param dt: step (s).
    :return: time of the first step of the final run under the threshold; ``inf`` if the last step
        is above it (no convergence within the series).
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 1 or errors.size == 0:
        raise ValueError(f"errors must be a non-empty 1-D series, got shape {errors.shape}")
    above = np.flatnonzero(errors > threshold)
    if above.size == 0:
        return 0.0
    if above[-1] == errors.size - 1:
        return float("inf")
    return float((above[-1] + 1) * dt)
