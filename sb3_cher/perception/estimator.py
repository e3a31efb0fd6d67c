"""Relative-rotation estimators with one interface: the PointNet, ICP, FPFH + RANSAC and a hybrid.

Convention: ``relative_rotation(cloud_a, cloud_b)`` returns the rotation ``R`` that takes frame a to
frame b about the object's centre, ``p_b - c_b ~ R (p_a - c_a)`` in the clouds' own (common) coordinate
frame. Clouds may be ``(N, 3)`` (normals are then estimated with open3d) or ``(N, 6)`` (points and unit
normals), in any frame, position and scale: every method centres each cloud on its centroid and divides
both by one common scale first (:func:`sb3_cher.perception.sampling.normalize_pair`).

Example::

    from sb3_cher.perception import PoseEstimator, rotation_axis_angle

    estimator = PoseEstimator.pretrained(method="hybrid")
    rotation = estimator.relative_rotation(cloud_t0, cloud_t1)
    axis, angle = rotation_axis_angle(rotation)  # Eq. 17
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from sb3_cher.common.so3 import random_rotations, validate_rotation
from sb3_cher.common.threads import torch_threads
from sb3_cher.perception.free_space import FREE_SPACE_WEIGHT, fit_and_free_space, view_direction
from sb3_cher.perception.icp import (
    FPFHConfig,
    ICPConfig,
    SymmetricICPConfig,
    batched_symmetric_icp,
    fpfh_ransac_register,
    icp_register,
    registration_information,
    rotation_information,
    symmetric_icp_pair,
    symmetric_icp_register,
)
from sb3_cher.perception.pointnet import InferenceRotationNet, PointNetConfig, RelativeRotationNet
from sb3_cher.perception.preprocess import (
    MIN_POINTS,
    check_not_degenerate,
    estimate_normals,
    farthest_point_sample,
    validate_pair,
)
from sb3_cher.perception.sampling import normalize_pair

#: Settings of the hybrid's fast refinement: the default stages with at most 6 iterations per stage and
#: a 2e-3 step tolerance (0.11 deg; the reference uses 10 and 1e-5). A stage stops once an update is
#: below the tolerance, and Gauss-Newton's next step would be smaller still, so a loose tolerance costs
#: little: measured on 540 pairs (cube and satellites at 0.5-2.5 rad/s, unseen objects at 0-10, 10-45
#: and 45-180 deg from the identity and from the network), the same medians as 1e-4 to 0.03 deg (single
#: pairs move by at most 0.36 deg) with 5.4 instead of 7.8 iterations per pair in the tracking regime.
FAST_REFINEMENT = SymmetricICPConfig(max_iterations=6, tolerance=2e-3)

#: Settings of the hybrid's refinement of the network's estimate: :data:`FAST_REFINEMENT` with at most 4
#: iterations per stage. The network's own alignment iterations have already matched the clouds at
#: finer and finer distances, so where its estimate is in the right basin ICP converges within a few
#: steps; where it is not, the extra steps only wander (from the network, 84 % of uniform-rotation
#: pairs ran into the 6-step limit of the first stage). Measured on 150 pairs per magnitude bin (seed
#: 7, partial views, not the benchmark's seed): the same medians at 0-10 and 10-45 deg and the same
#: share within 5 deg at 45-180 deg (16.7 %) as 6 steps.
NETWORK_REFINEMENT = SymmetricICPConfig(max_iterations=4, tolerance=2e-3)

#: The hybrid's last stage for a global estimate (no ``init``): symmetric ICP with one tight stage (match
#: distance 0.1, matched normals within a cosine of 0.7), started from the refined estimate *and its
#: translation*. The refinement's coarse 0.3 stage is what finds the basin from the identity or the
#: network, but its optimum is not the truth's: started at the true rotation and translation it left
#: 6.5 % of the 10-45 deg pairs more than 5 deg off (the mug's turn about its axis: 9 of its 10 pairs),
#: the tight stage alone 2.5 and 4.0 % (partial views of the unseen objects, 200 pairs per seed, seeds
#: 4242 and 4243, not the benchmark's 123). As the hybrid's last stage, on the same pairs, share within
#: 5 deg / median: 10-45 deg 91.5 / 0.79 -> 94.0 / 0.71 % / deg (seed 4242) and 91.5 / 0.91 -> 92.5 / 0.82
#: (4243); 0-10 deg 98.0 / 0.58 -> 98.0 / 0.50 and 98.5 / 0.58 -> 98.0 / 0.51; 45-180 deg 13.5 -> 15.0 %
#: (4242). A looser tight stage (0.15) or two (0.15 then 0.08) gained less; started from the centroids'
#: translation instead of the refined one, every polish lost 2-8 points. Estimates from an ``init`` (the
#: tracker's prediction) are not polished: that path was tuned on its own.
#:
#: Since 2026-12-25 (session 16) the stage weights its residuals by a Cauchy kernel of scale 0.02
#: (``robust_scale``, twice the views' 1 % range noise): a point of one partial view with no counterpart
#: in the other, matched to the nearest edge, pulls the optimum less. Chosen on the same seeds 4242 and
#: 4243 (200 pairs per bin): from the truth, median 0.71 -> 0.55 and 0.81 -> 0.64 deg at 10-45 deg (within
#: 5 deg 96.0 -> 96.5 and 93.5 -> 96.0 %); as the hybrid's last stage, 10-45 deg 94.0 / 0.71 -> 93.5 / 0.55
#: and 92.5 / 0.82 -> 95.0 / 0.68 % / deg, 0-10 deg 98.0 / 0.50 -> 99.0 / 0.44 and 98.0 / 0.51 -> 98.5 /
#: 0.46. Scale 0.01 gave 93.5 / 0.58 and 94.0 / 0.65 at 10-45 deg.
POLISH_REFINEMENT = SymmetricICPConfig(stages=((0.1, 0.7),), robust_scale=0.02)

#: Identity-first cascade of ``"hybrid"``: accept the refined identity when at least this share of the
#: points finds a normal-compatible match (see :meth:`PoseEstimator._cascade` for the measurement).
CASCADE_FITNESS = 0.8

#: Alignment iterations the network runs at inference after its trained ones when it answers alone
#: (``"network"``), one per factor of its last trained iteration's distance weight ``beta``: six at 4x,
#: then four at 16x, matching more and more locally (as RPM-Net runs more, sharper iterations at test
#: time than in training). Chosen on partial-view pairs of the unseen objects drawn with seeds 4242 and
#: 4243 (60 per magnitude bin; not the benchmark's seed 123), network alone, median error / share within
#: 5 deg at 0-10 and 10-45 deg: none 1.21 / 98 %, 1.97 / 87 % and 1.20 / 100 %, 2.19 / 87 %; these
#: 0.47 / 100 %, 0.60 / 93 % and 0.50 / 100 %, 0.61 / 92 %; four at 4x and two at 16x 0.51 / 100 %,
#: 0.67 / 92 % and 0.51 / 100 %, 0.66 / 90 %; two more at 64x lowered the medians to 0.27-0.35 deg but
#: the share within 5 deg at 10-45 deg to 90 % on both seeds. open3d ICP on the same pairs: 0.73 / 93 %,
#: 0.94 / 90 % and 0.64 / 95 %, 1.25 / 88 %.
NETWORK_ALONE_EXTRA_BETA_FACTORS = (4.0,) * 6 + (16.0,) * 4
#: At most this many extra inference iterations (the default ten add about 1.1 ms per pair at batch 1:
#: the network alone 2.4-2.9 against 1.4 ms CPU on single pairs, 2026-12-24, one thread).
MAX_EXTRA_ITERATIONS = 64

METHODS = ("network", "icp", "symmetric_icp", "fpfh_ransac", "hybrid", "hybrid_reference")
#: The methods whose estimate ends in symmetric ICP (and so has its matches' information).
SYMMETRIC_ICP_METHODS = ("hybrid", "hybrid_reference", "symmetric_icp")
WEIGHTS_FORMAT = "sb3_cher.pose_estimator/1"
PRETRAINED_FILE = "pose_estimator.pt"
#: The record of the shipped weights (how they were made, and their SHA-256).
RECORD_FILE = "pose-estimator.json"


@dataclass
class PoseEstimate:
    """One registration of cloud a to cloud b: ``cloud_b ~ rotation @ cloud_a + translation``.

    :param rotation: ``(3, 3)`` rotation taking a to b.
    :param translation: ``(3,)`` translation, in the clouds' own (unnormalised) coordinates.
    :param fitness: share of a's points with a normal-compatible match in b after the alignment, at the
        refinement's coarsest match distance (0-1; :func:`~sb3_cher.perception.icp.symmetric_icp_register`).
        ``nan`` for methods that do not score their fit.
    :param source: ``"icp"`` (refined from ``init`` or the identity, the network not called),
        ``"network"`` (the network's estimate, refined by ICP for the hybrid), or the method's name for
        the classical baselines.
    :param network_calls: forward passes of the network this estimate took (0 or 1).
    :param translation_information: ``(3, 3)`` the final ICP fit's information about the translation
        (1/m^2 up to the residuals' variance, :func:`~sb3_cher.perception.icp.translation_information`),
        when :meth:`PoseEstimator.estimate` was asked for it; ``None`` otherwise.
    :param rotation_information: ``(3, 3)`` the same fit's information about the rotation (1/rad^2 up
        to the residuals' variance, lengths in units of the clouds' scale so that it does not depend on
        the object's size; :func:`~sb3_cher.perception.icp.rotation_information`), with the translation
        information; ``None`` otherwise.
    """

    rotation: np.ndarray
    translation: np.ndarray
    fitness: float
    source: str
    network_calls: int
    translation_information: np.ndarray | None = None
    rotation_information: np.ndarray | None = None


def pretrained_weights_path() -> Path:
    """Path of the weights shipped in ``sb3_cher/pretrained``."""
    return Path(str(resources.files("sb3_cher.pretrained").joinpath(PRETRAINED_FILE)))


def recorded_sha256(path: str | os.PathLike) -> str | None:
    """The SHA-256 that ``sb3_cher/pretrained/pose-estimator.json`` records for a shipped weights file
    (``pose_estimator.pt`` or its initial weights ``pose_estimator_full_surface.pt``), or ``None`` for a
    file that is not shipped."""
    path = Path(path)
    folder = pretrained_weights_path().parent
    try:
        if path.resolve().parent != folder.resolve():
            return None
    except OSError:
        return None
    if not (folder / RECORD_FILE).is_file():
        return None
    record = json.loads((folder / RECORD_FILE).read_text())
    digests = {record["weights"]: record.get("sha256")}
    initial = record.get("initial_weights") or {}
    if "file" in initial:
        digests[initial["file"]] = initial.get("sha256")
    return digests.get(path.name)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_weights(
    path: str | os.PathLike, model: RelativeRotationNet, class_names: Sequence[str], **metadata
) -> None:
    """Save a model in the format :meth:`PoseEstimator.from_weights` reads (plain tensors and primitives,
    so it loads with ``torch.load(weights_only=True)``)."""
    payload = {
        "format": WEIGHTS_FORMAT,
        "model_config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "class_names": list(class_names),
        "metadata": metadata,
    }
    torch.save(payload, path)


def read_weights_payload(path: str | os.PathLike, sha256: str | None = None) -> dict:
    """Read and check a weights file written by :func:`save_weights`; return its payload dict.

    Nothing in a file that fails a check reaches a model: a corrupt copy of the shipped weights (64
    flipped bytes loaded silently and answered 31 deg off), NaN weights (which failed later, inside an
    SVD), an empty or foreign file (``EOFError('')``, or torch's advice to load it with
    ``weights_only=False``) are each a ``ValueError`` that says which.

    :param sha256: the file's expected SHA-256 (hex); by default the one the shipped record holds for
        a shipped file (:func:`recorded_sha256`), none for other files.
    :raises ValueError: if the file is missing, empty, not a torch file, not in this format, has a
        digest other than ``sha256``, or holds non-finite weights.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"weights file {path} does not exist")
    if path.stat().st_size == 0:
        raise ValueError(f"weights file {path} is empty (0 bytes)")
    expected = sha256 if sha256 is not None else recorded_sha256(path)
    if expected is not None:
        actual = file_sha256(path)
        if actual != expected.lower():
            raise ValueError(
                f"weights file {path} has SHA-256 {actual[:16]}..., but its record says {expected[:16]}...: "
                "the file is corrupt or was replaced (reinstall sb3-cher to restore the shipped weights)"
            )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises EOFError, UnpicklingError, RuntimeError, ... on a bad file
        raise ValueError(
            f"{path} is not a weights file written by save_weights: torch.load failed "
            f"({type(error).__name__})"
        ) from error
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path} is not a {WEIGHTS_FORMAT} weights file")
    for key, kind in (("model_config", dict), ("state_dict", dict), ("class_names", list)):
        if not isinstance(payload.get(key), kind):
            raise ValueError(f"{path} lacks {key!r} (a {kind.__name__}): it is not a complete weights file")
    for name, tensor in payload["state_dict"].items():
        if not isinstance(tensor, torch.Tensor):
            raise ValueError(f"{path}: state_dict entry {name!r} is not a tensor")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{path}: weights {name!r} contain NaN or inf")
    return payload


def load_weights(
    path: str | os.PathLike, sha256: str | None = None
) -> tuple[RelativeRotationNet, list[str], dict]:
    """Load ``(model in eval mode, class names, metadata)`` saved by :func:`save_weights`.

    :param sha256: see :func:`read_weights_payload` (the shipped files are checked against their record).
    :raises ValueError: see :func:`read_weights_payload`; also when the weights do not fit the model
        their config describes.
    """
    payload = read_weights_payload(path, sha256)
    try:
        model = RelativeRotationNet(PointNetConfig.from_dict(payload["model_config"]))
        model.load_state_dict(payload["state_dict"])
    except (TypeError, ValueError, RuntimeError) as error:
        raise ValueError(
            f"{path}: the weights do not fit the model their config describes: {error}"
        ) from error
    model.eval()
    return model, list(payload["class_names"]), dict(payload.get("metadata", {}))


def _fraction(value: object, name: str, allow_none: bool = False) -> float | None:
    """A share of points in ``[0, 1]`` (or ``None`` where allowed), else a ``ValueError`` naming it."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or not 0 <= value <= 1:
        allowed = " or None" if allow_none else ""
        raise ValueError(f"{name} must be a share of points in [0, 1]{allowed}, got {value!r}")
    return float(value)


def _real_array(value: object, name: str) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers, else a ``ValueError`` naming ``name``
    (``np.asarray("eye", dtype=float)`` fails with numpy's words; a complex array would lose its
    imaginary part)."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nested sequences
        raise ValueError(f"{name} must be an array of real numbers, got {value!r:.100}") from error
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}: {value!r:.100}")
    return array.astype(np.float64)


def _count(value: object, name: str, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if not (np.isfinite(value) and value == int(value) and value >= minimum):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _beta_factors(factors: Sequence[float] | None, method: str) -> tuple[float, ...] | None:
    """The validated ``network_extra_beta_factors`` of a :class:`PoseEstimator` (``None``: the method's
    default, :data:`NETWORK_ALONE_EXTRA_BETA_FACTORS` for ``"network"``, the weights' config otherwise)."""
    if factors is None:
        return NETWORK_ALONE_EXTRA_BETA_FACTORS if method == "network" else None
    if isinstance(factors, (str, bytes)) or not isinstance(factors, Sequence):
        raise ValueError(
            f"network_extra_beta_factors must be a sequence of positive numbers, got {factors!r}"
        )
    values = []
    for factor in factors:
        if (
            isinstance(factor, (bool, np.bool_))
            or not isinstance(factor, numbers.Real)
            or not (np.isfinite(factor) and factor > 0)
        ):
            raise ValueError(f"network_extra_beta_factors must hold positive finite numbers, got {factors!r}")
        values.append(float(factor))
    if len(values) > MAX_EXTRA_ITERATIONS:
        raise ValueError(
            f"network_extra_beta_factors holds {len(values)} iterations, more than {MAX_EXTRA_ITERATIONS}"
        )
    return tuple(values)


class PoseEstimator:
    """Estimate the relative rotation between two point clouds of the same object.

    :param method: ``"network"`` (the PointNet); ``"icp"`` (open3d point-to-plane ICP from the identity,
        the classical baseline for small rotations); ``"symmetric_icp"`` (this package's symmetric,
        normal-compatible point-to-plane ICP from the identity, :func:`symmetric_icp_register`'s algorithm
        run compiled, :func:`batched_symmetric_icp`);
        ``"fpfh_ransac"`` (open3d global registration, then open3d ICP); ``"hybrid"`` (the network's
        estimate and the identity refined by symmetric ICP, :meth:`_refine`: the network finds the
        basin, ICP the last degree), run on the fast inference path (:class:`InferenceRotationNet` with
        compiled k-NN features, compiled :func:`batched_symmetric_icp`, whole batches at once); or
        ``"hybrid_reference"``, the same hybrid on the original path (the ``nn.Module`` forward and one
        numpy :func:`symmetric_icp_register` call per candidate and pair), kept as the reference the fast
        path is measured and tested against.
    :param model: the network for ``"network"``/``"hybrid"``; the shipped weights when ``None``.
    :param class_names: class names of the model's classification head.
    :param num_points: clouds with more points are thinned to this many (farthest-point sampling) before
        the network; the classical methods use every point.
    :param icp_config: open3d ICP settings (normalised units).
    :param symmetric_icp_config: symmetric ICP settings of ``"symmetric_icp"`` and of the reference
        hybrid's refinement.
    :param refinement_config: symmetric ICP settings of ``"hybrid"``'s refinement of the identity or
        ``init`` (:data:`FAST_REFINEMENT` if ``None``).
    :param network_refinement_config: symmetric ICP settings of ``"hybrid"``'s refinement of the network's
        estimate (:data:`NETWORK_REFINEMENT` if ``None``).
    :param fpfh_config: FPFH + RANSAC settings.
    :param cascade_fitness: the hybrid's identity-first cascade (:meth:`_cascade`): the identity is
        refined first, and a pair whose fit matches at least this share of the points is accepted without
        the network. ``None`` turns the cascade off (network first, then the identity, as
        ``"hybrid_reference"``). Default: :data:`CASCADE_FITNESS`.
    :param cascade_rmse: if set, an accepted pair's fit must also have an inlier RMS residual at or below
        this (normalised units).
    :param accept_fitness: the hybrid keeps the refined network output without trying the other
        candidates when symmetric ICP matches at least this share of the points (a converged fit
        measured 0.65-0.86 on test objects, a diverged one about 0.45).
    :param switch_margin: how much better another candidate's fit must be to replace it.
    :param max_input_points: every input cloud is first thinned to at most this many points (uniformly,
        fixed seed), before normal estimation, ICP and the network.
    :param inference_threads: torch threads for the network's forward passes (restored afterwards);
        ``None`` leaves torch's setting. One thread is the default because a pair or a small batch is
        too little work to split: with torch's default threads on a busy 2-core machine a pair took
        6-24 ms instead of 0.8-2.3 ms (measured here, 2026-12-15).
    :param network_starts: starting poses of the network's learned alignment iterations on the fast
        path (1-3: the first estimate, the correspondence branch's own estimate, the identity; each
        costs about a third of the iterations' time); ``None``: the weights' ``refine_hypotheses`` (3
        for the shipped file). ``"hybrid_reference"`` always uses the weights' setting. Two starts for
        ``"hybrid"`` (the identity is refined by its cascade's ICP anyway) were measured on the
        benchmark's clouds (seed 123, 100 pairs per bin and row): the magnitude bins and tracking rows
        unchanged within one pair, but RPM-Net's cropped, translated protocol worse (median 1.41 ->
        3.45 deg, mean 59.9 -> 65.9 deg with Euler sampling; 0.29 -> 0.33 and 38.4 -> 44.4 deg
        axis-angle), so the default stays the weights' setting.
    :param polish_config: the hybrid's last stage for a global estimate (no ``init``): symmetric ICP from
        the refined rotation and translation with these settings (:data:`POLISH_REFINEMENT`); its fit is
        scored as the refinement's (:attr:`refinement_config`'s coarsest stage), so ``fitness`` means the
        same with or without it. ``None``: no polish. ``"hybrid_reference"`` never polishes (it is the
        reference of the refinement before it).
    :param network_extra_beta_factors: alignment iterations the network runs at inference after its
        trained ones, one per factor: a copy of the last trained iteration with its distance weight
        ``beta`` times the factor (sharper, more local matching, no ICP).
        ``None``: :data:`NETWORK_ALONE_EXTRA_BETA_FACTORS` for ``"network"``, none for the hybrids (their
        ICP does the last degree, and in the tracking loop sharper matching settled the hybrid's global
        estimates on symmetric copies of the satellite, ``docs/modules/perception.md``); ``()``: none.
    :param global_starts: ``"hybrid"`` only: for a pair the cascade sends on to the network, also refine
        this many fixed starting rotations (uniform over SO(3)) and keep, out of them and the pair's own
        refined estimate, the pose that scores best by fit and free space (:meth:`_global_search`). It is
        for large rotations between two views from one sensor (re-acquisition after lost scans), where
        the network's basin is often wrong; each start costs one refinement (about 0.3 ms here). ``0``
        (default): none, which keeps the latency goals (``benchmarks/results/pose_estimation.md``).
    :param free_space_weight: the global search's score is ``fitness - free_space_weight * violations``
        (:func:`~sb3_cher.perception.free_space.fit_and_free_space`, the sensor's direction from the
        normals); ``0`` scores by the fit alone. Default
        :data:`~sb3_cher.perception.free_space.FREE_SPACE_WEIGHT`. Pairs that are not two views from one
        sensor skip the search.
    """

    def __init__(
        self,
        method: str = "network",
        model: RelativeRotationNet | None = None,
        class_names: Sequence[str] | None = None,
        num_points: int = 128,
        icp_config: ICPConfig | None = None,
        symmetric_icp_config: SymmetricICPConfig | None = None,
        refinement_config: SymmetricICPConfig | None = None,
        network_refinement_config: SymmetricICPConfig | None = None,
        fpfh_config: FPFHConfig | None = None,
        accept_fitness: float = 0.8,
        switch_margin: float = 0.1,
        cascade_fitness: float | None = CASCADE_FITNESS,
        cascade_rmse: float | None = None,
        max_input_points: int = 1024,
        inference_threads: int | None = 1,
        network_starts: int | None = None,
        network_extra_beta_factors: Sequence[float] | None = None,
        polish_config: SymmetricICPConfig | None = POLISH_REFINEMENT,
        global_starts: int = 0,
        free_space_weight: float = FREE_SPACE_WEIGHT,
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
        num_points = _count(num_points, "num_points", MIN_POINTS)
        max_input_points = _count(
            max_input_points, f"max_input_points (>= num_points = {num_points})", num_points
        )
        self.max_input_points = max_input_points
        if inference_threads is not None:
            inference_threads = _count(inference_threads, "inference_threads (or None)", 1)
        self.inference_threads = inference_threads
        if network_starts is not None:
            network_starts = _count(network_starts, "network_starts (1-3, or None)", 1)
            if network_starts > 3:
                raise ValueError(f"network_starts must be 1, 2 or 3 (or None), got {network_starts}")
        accept_fitness = _fraction(accept_fitness, "accept_fitness")
        switch_margin = _fraction(switch_margin, "switch_margin")
        cascade_fitness = _fraction(cascade_fitness, "cascade_fitness", allow_none=True)
        if cascade_rmse is not None and (
            isinstance(cascade_rmse, (bool, np.bool_))
            or not isinstance(cascade_rmse, numbers.Real)
            or not (np.isfinite(cascade_rmse) and cascade_rmse > 0)
        ):
            raise ValueError(f"cascade_rmse must be a positive RMS residual or None, got {cascade_rmse!r}")
        if model is not None and not isinstance(model, RelativeRotationNet):
            raise ValueError(
                f"model must be a RelativeRotationNet (e.g. from load_weights), got {type(model).__name__}"
            )
        self.method = method
        self.num_points = num_points
        self.icp_config = icp_config or ICPConfig()
        self.symmetric_icp_config = symmetric_icp_config or SymmetricICPConfig()
        self.refinement_config = refinement_config or FAST_REFINEMENT
        self.network_refinement_config = network_refinement_config or NETWORK_REFINEMENT
        if polish_config is not None and not isinstance(polish_config, SymmetricICPConfig):
            raise ValueError(
                f"polish_config must be a SymmetricICPConfig or None, got {type(polish_config).__name__}"
            )
        self.polish_config = polish_config
        self.accept_fitness = float(accept_fitness)
        self.switch_margin = float(switch_margin)
        self.cascade_fitness = None if cascade_fitness is None else float(cascade_fitness)
        self.cascade_rmse = None if cascade_rmse is None else float(cascade_rmse)
        self.fpfh_config = fpfh_config or FPFHConfig()
        self.class_names = list(class_names) if class_names is not None else []
        self.model: RelativeRotationNet | None = None
        self._inference: InferenceRotationNet | None = None
        #: Extra inference iterations of the network (``None``: the weights' config).
        self.network_extra_beta_factors = _beta_factors(network_extra_beta_factors, method)
        if method in ("network", "hybrid", "hybrid_reference"):
            if model is None:
                model, names, _ = load_weights(pretrained_weights_path())
                self.class_names = self.class_names or names
            self.model = model.eval()
            # Folded batch norms etc.: a snapshot of the weights now (see InferenceRotationNet).
            self._inference = InferenceRotationNet(self.model, self.network_extra_beta_factors)
        #: Starting poses of the network's alignment iterations on the fast path (``None``: the weights').
        self.network_starts = network_starts
        global_starts = _count(global_starts, "global_starts (0: no global search)", 0)
        if global_starts and method != "hybrid":
            raise ValueError(f"global_starts is an option of method 'hybrid', not {method!r}")
        if (
            isinstance(free_space_weight, (bool, np.bool_))
            or not isinstance(free_space_weight, numbers.Real)
            or not (np.isfinite(free_space_weight) and free_space_weight >= 0)
        ):
            raise ValueError(f"free_space_weight must be a finite number >= 0, got {free_space_weight!r}")
        self.global_starts = global_starts
        self.free_space_weight = float(free_space_weight)
        #: The global search's fixed starting rotations (uniform over SO(3), seed 0): the same for every pair.
        self._global_start_rotations = random_rotations(global_starts, np.random.default_rng(0))

    @classmethod
    def pretrained(
        cls, method: str = "hybrid", path: str | os.PathLike | None = None, **kwargs
    ) -> PoseEstimator:
        """The estimator with the shipped weights (or the weights file at ``path``), on the CPU; by
        default the most accurate method, ``"hybrid"`` (``benchmarks/results/pose_estimation.md``)."""
        model, names, _ = load_weights(path or pretrained_weights_path())
        return cls(method=method, model=model, class_names=names, **kwargs)

    # ------------------------------------------------------------------ preparation
    def _thin_input(self, cloud: np.ndarray) -> np.ndarray:
        """At most :attr:`max_input_points` points, drawn uniformly (fixed seed), before any other stage:
        normal estimation, ICP and the network all cost at least linear, ICP quadratic, time in the
        points, and a few hundred points already pin a rotation down."""
        if len(cloud) <= self.max_input_points:
            return cloud
        keep = np.random.default_rng(0).choice(len(cloud), size=self.max_input_points, replace=False)
        return cloud[np.sort(keep)]

    def _prepare_scaled(
        self, cloud_a: np.ndarray, cloud_b: np.ndarray, viewpoint: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """Validated, thinned, normalised pair and how to undo the normalisation:
        ``(a, b, centroid_a, centroid_b, scale)`` with ``a = (cloud_a - centroid_a) / scale``."""
        a, b = validate_pair(cloud_a, cloud_b)
        a, b = self._with_normals(a, "cloud_a", viewpoint), self._with_normals(b, "cloud_b", viewpoint)
        centroid_a = a[:, :3].astype(np.float64).mean(axis=0)
        centroid_b = b[:, :3].astype(np.float64).mean(axis=0)
        a, b, scale = normalize_pair(a, b, unit_normals=True)
        return a, b, centroid_a, centroid_b, scale

    def _with_normals(self, cloud: np.ndarray, name: str, viewpoint: np.ndarray | None) -> np.ndarray:
        """One validated cloud thinned, with normals (estimated for ``(N, 3)`` clouds), checked not
        degenerate."""
        cloud = self._thin_input(cloud)
        if cloud.shape[1] == 3:
            cloud = estimate_normals(cloud.astype(np.float64), viewpoint=viewpoint)
        check_not_degenerate(cloud, name)
        return cloud

    def _prepare(
        self, cloud_a: np.ndarray, cloud_b: np.ndarray, viewpoint: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self._prepare_scaled(cloud_a, cloud_b, viewpoint)[:2]

    def _thin(self, cloud: np.ndarray) -> np.ndarray:
        """At most :attr:`num_points` points for the network, by farthest-point sampling (open3d's)."""
        if len(cloud) <= self.num_points:
            return cloud
        return farthest_point_sample(cloud, self.num_points)

    # ------------------------------------------------------------------ estimation
    def _network(
        self, pairs: list[tuple[np.ndarray, np.ndarray]], hypotheses: bool = False, reference: bool = False
    ) -> np.ndarray:
        """Network rotations ``(B, 3, 3)``, or all candidates ``(B, H, 3, 3)`` with ``hypotheses=True``;
        on the fast inference twin unless ``reference`` (the ``nn.Module`` itself)."""
        assert self.model is not None and self._inference is not None
        model = self.model if reference else self._inference
        thinned = [(self._thin(a), self._thin(b)) for a, b in pairs]
        if len(pairs) == 1 and not (hypotheses or reference) and self._inference.has_one_pair_kernel:
            # Batch 1: the forward pass in compiled calls, no tensors (rotation_one_pair).
            return self._inference.rotation_one_pair(*thinned[0], self.network_starts)[None]
        out: np.ndarray | None = None
        # One forward pass per group of equally sized clouds.
        groups: dict[tuple[int, int], list[int]] = {}
        for i, (a, b) in enumerate(thinned):
            groups.setdefault((len(a), len(b)), []).append(i)
        with torch.inference_mode(), torch_threads(self.inference_threads):
            for indices in groups.values():
                a = torch.as_tensor(np.stack([thinned[i][0] for i in indices]), dtype=torch.float32)
                b = torch.as_tensor(np.stack([thinned[i][1] for i in indices]), dtype=torch.float32)
                if reference:  # the nn.Module: its config's starting poses, as always
                    result = model.hypotheses(a, b) if hypotheses else model(a, b)[0]
                else:
                    starts = self.network_starts
                    result = model.hypotheses(a, b, starts) if hypotheses else model(a, b, starts, False)[0]
                if out is None:
                    out = np.empty((len(pairs), *result.shape[1:]))
                out[indices] = result.double().numpy()
        return out

    def _refine_reference(self, a: np.ndarray, b: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Symmetric ICP from the network's candidates (:meth:`RelativeRotationNet.hypotheses`).

        The refined first candidate (the network's output) is kept unless it matches fewer than
        ``accept_fitness`` of the points and a later candidate's refinement matches ``switch_margin``
        more. The margin matters on symmetric objects: a symmetric copy of the truth fits a cube about
        as well as the truth (measured fitness 0.88 vs 0.86), so only a clearly better fit may replace
        the network's own estimate."""
        best = symmetric_icp_register(a, b, candidates[0], self.symmetric_icp_config)
        for candidate in candidates[1:]:
            if best.fitness >= self.accept_fitness:
                break
            result = symmetric_icp_register(a, b, candidate, self.symmetric_icp_config)
            if result.fitness > best.fitness + self.switch_margin:
                best = result
        return best.rotation

    def _symmetric_icp(
        self,
        pairs: list[tuple[np.ndarray, np.ndarray]],
        init: np.ndarray | None,
        config: SymmetricICPConfig | None = None,
        init_translation: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Compiled symmetric ICP of every pair from ``init`` ``(B, 3, 3)`` (identity if ``None``) and
        ``init_translation`` ``(B, 3)`` (the centroids aligned if ``None``) with ``config`` (the hybrid's
        fast :attr:`refinement_config` if ``None``): ``(rotations (B, 3, 3), translations (B, 3),
        fitness (B,), inlier RMSE (B,))``, each group of equally sized pairs in one
        :func:`batched_symmetric_icp` call."""
        config = config or self.refinement_config
        if len(pairs) == 1:  # one pair (batch 1): straight to the kernel, no grouping and stacking
            (a, b), start = pairs[0], None if init is None else init[0]
            shift = None if init_translation is None else init_translation[0]
            result = symmetric_icp_pair(a, b, start, config, shift)
            return (
                result.rotation[None],
                np.asarray(result.translation, dtype=np.float64)[None],
                np.array([result.fitness]),
                np.array([result.inlier_rmse]),
            )
        rotation, translation = np.empty((len(pairs), 3, 3)), np.empty((len(pairs), 3))
        fitness, rmse = np.empty(len(pairs)), np.empty(len(pairs))
        groups: dict[tuple[int, int], list[int]] = {}
        for i, (a, b) in enumerate(pairs):
            groups.setdefault((len(a), len(b)), []).append(i)
        for indices in groups.values():
            a = np.stack([pairs[i][0] for i in indices])
            b = np.stack([pairs[i][1] for i in indices])
            start = None if init is None else init[indices]
            shift = None if init_translation is None else init_translation[indices]
            r, t, f, e = batched_symmetric_icp(a, b, start, config, shift)
            rotation[indices], translation[indices], fitness[indices], rmse[indices] = r, t, f, e
        return rotation, translation, fitness, rmse

    def _polish(
        self, pairs: list[tuple[np.ndarray, np.ndarray]], rotation: np.ndarray, translation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The hybrid's last stage (:attr:`polish_config`) from refined rotations ``(B, 3, 3)`` and their
        translations ``(B, 3)``: ``(rotations, translations)``, unchanged without a polish."""
        if self.polish_config is None:
            return rotation, translation
        rotation, translation, _, _ = self._symmetric_icp(pairs, rotation, self.polish_config, translation)
        return rotation, translation

    def _refine(
        self,
        pairs: list[tuple[np.ndarray, np.ndarray]],
        network: np.ndarray,
        identity: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Batched twin of :meth:`_refine_reference` with candidates ``(network, identity)``: ``(rotations
        (B, 3, 3), translations (B, 3))``.

        Symmetric ICP refines every pair's network estimate at once; the pairs whose fit stays below
        ``accept_fitness`` then refine the identity, again at once (or take it from ``identity``,
        ``(rotations, fitness)`` already refined by the cascade), and keep it if it fits
        ``switch_margin`` better: the same decision as the reference loop. ``identity`` is ``(rotations,
        translations, fitness)``."""
        config = self.network_refinement_config
        rotation, translation, fitness, _ = self._symmetric_icp(pairs, network, config)
        retry = np.flatnonzero(fitness < self.accept_fitness)
        if len(retry):
            if identity is None:
                alt, alt_translation, alt_fitness, _ = self._symmetric_icp([pairs[i] for i in retry], None)
            else:
                alt, alt_translation, alt_fitness = (part[retry] for part in identity)
            better = alt_fitness > fitness[retry] + self.switch_margin
            rotation[retry[better]] = alt[better]
            translation[retry[better]] = alt_translation[better]
        return rotation, translation

    def _global_search(
        self,
        pairs: list[tuple[np.ndarray, np.ndarray]],
        rotation: np.ndarray,
        translation: np.ndarray,
        viewpoint: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """With :attr:`global_starts`, each pair's pose out of its refined estimate ``(rotation (B, 3, 3),
        translation (B, 3))`` and the refinements of the fixed starting rotations, the best by
        ``fitness - free_space_weight * violations``; unchanged without global starts.

        On two partial views that share little surface, a wrong pose that slides the shared part into a
        tighter fit nearly always exists, so the fit alone picks worse the more starts it sees; most
        such poses put points where the sensor's rays passed through empty space, which the free-space
        term counts (``benchmarks/results/pose_refinement_ceiling.md``). A pair whose normals are not
        oriented towards one sensor (:func:`~sb3_cher.perception.free_space.view_direction`: whole or
        cropped surfaces) keeps its own estimate: there the fit alone would choose, and it chooses worse
        the more starts it sees. ``viewpoint``: the sensor's position in a single pair's normalised frame
        a, if known (:meth:`estimate`); else its direction comes from the normals."""
        if not self.global_starts:
            return rotation, translation
        count = self.global_starts + 1
        rotation, translation = rotation.copy(), translation.copy()
        for i, (a, b) in enumerate(pairs):
            try:
                view_direction(a, b, viewpoint)  # checked before the refinements it would waste
            except ValueError:
                # Not two views from one sensor: no free space, and the fit alone picks worse the more
                # starts it sees, so the pair keeps its own estimate.
                continue
            # The pair's own estimate first, from its own translation; the starts with the centroids aligned.
            init = np.concatenate([rotation[i][None], self._global_start_rotations])
            shift = np.full((count, 3), np.nan)
            shift[0] = translation[i]
            clouds_a, clouds_b = np.repeat(a[None], count, 0), np.repeat(b[None], count, 0)
            r, t, fitness, _ = batched_symmetric_icp(clouds_a, clouds_b, init, self.refinement_config, shift)
            score = fit_and_free_space(a, b, r, t, fitness, self.free_space_weight, viewpoint)
            best = int(np.argmax(score))
            rotation[i], translation[i] = r[best], t[best]
        return rotation, translation

    def _cascade(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """The hybrid, identity first: refine the identity for every pair (fast, batched); accept the
        pairs whose fit matches at least ``cascade_fitness`` of the points (and, if set, has an inlier
        RMSE at or below ``cascade_rmse``); run the network and :meth:`_refine` only for the rest, which
        reuses their refined identity as its second candidate. Between consecutive scans of a tracked
        object (1-7 deg per frame) nearly every pair is accepted, so the network is skipped there; a
        large rotation leaves ICP from the identity in a poor local minimum whose fit stays below the
        threshold, and goes on to the network."""
        rotation, translation, fitness, rmse = self._symmetric_icp(pairs, None)
        accept = fitness >= self.cascade_fitness
        if self.cascade_rmse is not None:
            accept &= rmse <= self.cascade_rmse
        rest = np.flatnonzero(~accept)
        if len(rest):
            subset = [pairs[i] for i in rest]
            identity = (rotation[rest], translation[rest], fitness[rest])
            refined = self._refine(subset, self._network(subset), identity)
            rotation[rest], translation[rest] = self._global_search(subset, *refined)
        return rotation, translation

    def _estimate(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        if self.method == "network":
            return self._network(pairs)
        if self.method == "hybrid":
            if self.cascade_fitness is not None:
                rotation, translation = self._cascade(pairs)
            else:
                # Candidates: the network's estimate, then the identity (right for the small rotations
                # between consecutive scans, where a wrong network basin would otherwise stick).
                rotation, translation = self._global_search(pairs, *self._refine(pairs, self._network(pairs)))
            return self._polish(pairs, rotation, translation)[0]
        if self.method == "hybrid_reference":
            network = self._network(pairs, reference=True)
            identity = np.eye(3)
            return np.stack(
                [self._refine_reference(a, b, np.stack([r, identity])) for (a, b), r in zip(pairs, network)]
            )
        if self.method == "icp":
            return np.stack([icp_register(a, b, config=self.icp_config).rotation for a, b in pairs])
        if self.method == "symmetric_icp":
            return self._symmetric_icp(pairs, None, self.symmetric_icp_config)[0]
        return np.stack(
            [fpfh_ransac_register(a, b, self.fpfh_config, self.icp_config).rotation for a, b in pairs]
        )

    def _refine_one(
        self,
        a: np.ndarray,
        b: np.ndarray,
        start: np.ndarray | None,
        shift: np.ndarray | None = None,
        config: SymmetricICPConfig | None = None,
    ) -> tuple:
        """Fast symmetric ICP of one normalised pair from rotation ``start`` and translation ``shift``
        (centroids aligned if ``None``) with ``config`` (:attr:`refinement_config` if ``None``):
        ``(rotation, translation, fitness)``."""
        result = symmetric_icp_pair(a, b, start, config or self.refinement_config, shift)
        return result.rotation, result.translation, result.fitness

    def _fit(self, a: np.ndarray, b: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> float:
        """The fitness of a pose of one normalised pair scored as every other hybrid fit (the
        refinement's coarsest stage, no iteration), so that a caller's fitness thresholds mean the same
        after the polish or the global search."""
        scoring = replace(self.refinement_config, max_iterations=0)
        return self._refine_one(a, b, rotation, translation, scoring)[2]

    def estimate(
        self,
        cloud_a: np.ndarray,
        cloud_b: np.ndarray,
        init: np.ndarray | None = None,
        viewpoint: np.ndarray | None = None,
        init_translation: np.ndarray | None = None,
        information: bool = False,
    ) -> PoseEstimate:
        """Register cloud a to cloud b: rotation, translation, fit score and which stage produced it.

        For ``"hybrid"``, symmetric ICP first refines ``init`` (a guess of the rotation, e.g. a tracker's
        prediction; the identity if ``None``); a fit matching at least ``cascade_fitness`` of the points
        is accepted without the network (``source="icp"``). Otherwise the network's estimate is refined
        too and kept unless the first fit is ``switch_margin`` better (``source="network"``). Without a
        cascade (``cascade_fitness=None``) the network always runs; with :attr:`global_starts` the network's
        path ends in the global search (:meth:`_global_search`, the sensor's direction from ``viewpoint``
        if given), its answer still ``source="network"``. ``"symmetric_icp"`` and ``"icp"`` refine
        ``init``; ``"network"`` ignores it (a global estimate).

        :param cloud_a: ``(N, 3)`` or ``(N, 6)`` float array, frame a (any frame, position and scale).
        :param cloud_b: ``(M, 3)`` or ``(M, 6)`` float array of the same dtype and width, frame b.
        :param init: ``(3, 3)`` rotation guess taking a to b.
        :param viewpoint: the sensor's position (3,), to orient estimated normals of ``(N, 3)`` clouds
            towards it (a partial scan has no inside to point away from).
        :param init_translation: ``(3,)`` translation guess with ``init`` (``cloud_b ~ init @ cloud_a +
            init_translation``, the clouds' coordinates). Without it ICP starts by aligning the
            centroids, which is wrong by the shift of the visible part between two partial views of a
            turning object; a tracker that knows the spin centre ``c`` passes ``c - init @ c``.
        :param information: also return the final fit's information about the translation and the
            rotation (``translation_information``, ``rotation_information``; the ICP methods
            ``"hybrid"`` and ``"symmetric_icp"`` only, one more match of the clouds).
        :raises ValueError: on empty, too small, non-finite, degenerate or mismatched clouds or a bad
            ``init``.
        """
        start = None
        if init is not None:
            start = _real_array(init, "init")
            if start.shape != (3, 3) or not np.all(np.isfinite(start)):
                raise ValueError(f"init must be a finite (3, 3) rotation, got shape {start.shape}")
            start = validate_rotation(start, "init")  # the package's one rotation check and tolerance
        if viewpoint is not None:
            viewpoint = _real_array(viewpoint, "viewpoint")
            if viewpoint.shape != (3,) or not np.all(np.isfinite(viewpoint)):
                raise ValueError(f"viewpoint must be a finite (3,) position, got {viewpoint!r}")
        if init_translation is not None:
            init_translation = _real_array(init_translation, "init_translation")
            if start is None or init_translation.shape != (3,) or not np.all(np.isfinite(init_translation)):
                raise ValueError("init_translation must be a finite (3,) vector and needs init")
        a, b, centroid_a, centroid_b, scale = self._prepare_scaled(cloud_a, cloud_b, viewpoint)
        shift = None
        if init_translation is not None:
            # b' = R a' + t' in normalised coordinates (a' = (a - c_a) / scale, the same for b).
            shift = (start @ centroid_a + init_translation - centroid_b) / scale
        calls, source = 0, self.method
        if self.method in SYMMETRIC_ICP_METHODS:
            rotation, translation, fitness = self._refine_one(a, b, start, shift)
            source = "icp"
            if self.method != "symmetric_icp" and (
                self.cascade_fitness is None or fitness < self.cascade_fitness
            ):
                calls = 1
                r_net, t_net, f_net = self._refine_one(
                    a, b, self._network([(a, b)])[0], config=self.network_refinement_config
                )
                if f_net >= self.accept_fitness or not fitness > f_net + self.switch_margin:
                    rotation, translation, fitness, source = r_net, t_net, f_net, "network"
                if self.global_starts:
                    # The batched path's search, with the sensor's true direction where it is known.
                    sensor = None if viewpoint is None else (viewpoint - centroid_a) / scale
                    pose = (rotation[None], np.asarray(translation)[None])
                    found = self._global_search([(a, b)], *pose, viewpoint=sensor)
                    rotation, translation = found[0][0], found[1][0]
                    fitness = self._fit(a, b, rotation, translation)
            if self.method == "hybrid" and start is None and self.polish_config is not None:
                rotation, translation, _ = self._refine_one(a, b, rotation, translation, self.polish_config)
                fitness = self._fit(a, b, rotation, translation)
        elif self.method == "network":
            calls, source = 1, "network"
            rotation, translation, fitness = self._network([(a, b)])[0], np.zeros(3), float("nan")
        elif self.method == "icp":
            result = icp_register(a, b, init=start, config=self.icp_config)
            rotation, translation, fitness = result.rotation, result.translation, result.fitness
        else:
            result = fpfh_ransac_register(a, b, self.fpfh_config, self.icp_config)
            rotation, translation, fitness = result.rotation, result.translation, result.fitness
        translation_info = rotation_info = None
        if information and self.method in SYMMETRIC_ICP_METHODS:
            config = self.network_refinement_config if source == "network" else self.refinement_config
            rotation_info, translation_info = registration_information(a, b, rotation, translation, config)
            # Normalised lengths are metres / scale: information in 1/m^2 is divided by scale^2.
            translation_info = translation_info / scale**2
        # Undo the normalisation: b = scale * b' + c_b and b' = R a' + t' with a' = (a - c_a) / scale.
        translation = centroid_b - rotation @ centroid_a + scale * np.asarray(translation, dtype=np.float64)
        return PoseEstimate(
            np.asarray(rotation), translation, float(fitness), source, calls, translation_info, rotation_info
        )

    def relative_rotation(
        self, cloud_a: np.ndarray, cloud_b: np.ndarray, init: np.ndarray | None = None
    ) -> np.ndarray:
        """Rotation ``(3, 3)`` taking cloud a to cloud b (see the module docstring for the convention).

        :param cloud_a: ``(N, 3)`` or ``(N, 6)`` float array, frame a.
        :param cloud_b: ``(M, 3)`` or ``(M, 6)`` float array of the same dtype and width, frame b.
        :param init: a rotation guess to refine first (see :meth:`estimate`); ``None``: the batched path
            of :meth:`relative_rotations` for one pair.
        :raises ValueError: on empty, too small, non-finite, degenerate or mismatched clouds.
        """
        if init is not None:
            return self.estimate(cloud_a, cloud_b, init=init).rotation
        return self._estimate([self._prepare(cloud_a, cloud_b)])[0]

    def rotation_information(self, cloud: np.ndarray, viewpoint: np.ndarray | None = None) -> np.ndarray:
        """How well a registration against this cloud can pin down a rotation: the information
        ``(3, 3)`` of the cloud matched to itself about the rotation
        (:func:`~sb3_cher.perception.icp.rotation_information` at the identity, with the refinement's
        finest match distance and the same preparation as :meth:`estimate`). Its eigenvalues grow with
        the points matched and their lever arms across the normals: a scan of an antenna tip a few cm
        from the sensor, or of one plate seen face-on, has small ones.

        :param cloud: ``(N, 3)`` or ``(N, 6)`` float array.
        :param viewpoint: the sensor's position (3,), to orient estimated normals.
        :raises ValueError: on an empty, too small, non-finite or degenerate cloud.
        """
        # The cloud matched to itself: prepared (normals estimated) once.
        prepared = self._with_normals(validate_pair(cloud, cloud)[0], "cloud", viewpoint)
        a, _, _ = normalize_pair(prepared, prepared, unit_normals=True)
        return rotation_information(a, a, np.eye(3), np.zeros(3), self.refinement_config)

    def relative_rotations(
        self, clouds_a: Sequence[np.ndarray], clouds_b: Sequence[np.ndarray]
    ) -> np.ndarray:
        """Batched :meth:`relative_rotation`: ``(B, N, C)`` arrays or sequences of clouds -> ``(B, 3, 3)``.

        The network evaluates the whole batch in one pass and the hybrid's ICP refines it at once, which is
        faster per pair than single calls.
        """
        if len(clouds_a) != len(clouds_b):
            raise ValueError(f"got {len(clouds_a)} clouds a but {len(clouds_b)} clouds b")
        if len(clouds_a) == 0:
            raise ValueError("empty batch of clouds")
        pairs = [self._prepare(a, b) for a, b in zip(clouds_a, clouds_b)]
        return self._estimate(pairs)

    def classify(self, cloud_a: np.ndarray, cloud_b: np.ndarray) -> tuple[str, np.ndarray]:
        """Object class of a pair from the network's classification head (which reads ``P_c`` or the
        pooled global features, :attr:`~sb3_cher.perception.pointnet.PointNetConfig.classifier_input`):
        ``(name, probabilities over class_names)``."""
        if self.model is None or self.model.classifier is None:
            raise ValueError("this estimator has no network with a classification head")
        a, b = self._prepare(cloud_a, cloud_b)
        assert self._inference is not None
        with torch_threads(self.inference_threads):
            logits = self._inference.class_logits(
                torch.as_tensor(self._thin(a)[None], dtype=torch.float32),
                torch.as_tensor(self._thin(b)[None], dtype=torch.float32),
            )
        probabilities = torch.softmax(logits[0], dim=0).numpy()
        index = int(np.argmax(probabilities))
        name = self.class_names[index] if index < len(self.class_names) else str(index)
        return name, probabilities
