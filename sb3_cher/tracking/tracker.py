"""One home for the chain from a scan to predicted target points: :class:`TargetTracker`.

Each control step a sensor's scan of a spinning object goes in, the predicted target points come out::

    tracker = TargetTracker(PoseEstimator.pretrained(method="hybrid"), dt=0.05, horizon_steps=2)
    tracker.reset(first_scan, grasp_points, t=0.0)
    for each control step:
        step = tracker.update(scan, t, viewpoint=sensor_position)   # a TrackerStep
        goals = step.predicted_targets                               # (k, 3)

The tracker owns

- the **scans' thinning**: every scan, the first included, is thinned on a ``voxel_size`` grid (1 cm)
  before anything else, so a part that passes close to the sensor, where the returns per unit of
  surface are many times those of the rest, does not outweigh the object in the registrations;
- the **pose estimator** (any object with ``estimate(cloud_a, cloud_b, init=None, viewpoint=None)``
  returning ``rotation``, ``translation``, ``fitness``, ``source`` and ``network_calls``, such as
  :class:`sb3_cher.perception.PoseEstimator`; :class:`GroundTruthEstimator` is the simulator's truth
  behind the same interface);
- the **anchor**: the first keyframe, the first scan unless a scan before the spin is accepted pins
  the rotation ``reanchor_ratio`` times better (its rotational information; a first view of an
  antenna tip just in front of the sensor pins almost nothing), whose orientation since the reset is
  then carried back on the consensus rate;
- the **keyframes**: scans whose orientation since :meth:`TargetTracker.reset` is known. Each scan is
  registered against the keyframe whose orientation is nearest the predicted one (the same side of the
  object faced the sensor then), with ICP started from the predicted rotation; when the fit degrades
  (the visible side has changed) or the object has turned ``keyframe_spacing_deg`` from every
  keyframe, the scan becomes a new keyframe. Coming back to an orientation seen
  before registers against the old keyframe again, so the orientation does not drift turn after turn.
  The keyframes' orientations are kept on the spin model, rotations about the chain's spin axis
  (``axis_keyframes``), which takes out the part of the chain's error off that axis;
- the **spin centre** (:class:`~sb3_cher.tracking.center.TransformCenterEstimator`): from the rigid
  transforms, ``t = (I - R) c``, not from centroids, which move with what a partial view shows;
- the **predictor** (:class:`~sb3_cher.tracking.TargetPredictor`) with its gate and consensus;
- **re-acquisition**: while the spin is not yet accepted, or after ``reacquire_after`` dropped scans
  in a row, the prediction is not trusted to start ICP: the scan is registered against the last
  keyframe with ``init=None``, the estimator's global (network) estimate, and the gate checks it.

Grasp points are never observed after the reset: they are predicted from the estimated motion, so a
point that turns out of the sensor's view is carried through.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sb3_cher.common.so3 import (
    exp_map,
    log_map,
    nearest_rotation_about,
    validate_points,
    validate_real,
    validate_rotation,
    validate_vector,
)
from sb3_cher.perception.preprocess import voxel_thin
from sb3_cher.tracking.center import TransformCenterEstimator
from sb3_cher.tracking.predictor import PREDICTION_METHODS, TargetPredictor

#: Fewer points than this in a scan count as a dropout (the sensor saw almost nothing).
MIN_SCAN_POINTS = 16
#: Side (m) of the voxel grid every scan is thinned on (``TargetTracker(voxel_size=)``; chosen in
#: ``docs/modules/tracking.md``).
DEFAULT_VOXEL_SIZE = 0.01
#: Largest residual (m) of a transform against the settled centre estimate (``TargetTracker(center_gate=)``;
#: chosen in ``docs/modules/tracking.md``).
DEFAULT_CENTER_GATE = 0.1
#: How many times the anchor's rotational information a scan before the spin is accepted must hold
#: to replace it (``TargetTracker(reanchor_ratio=)``; chosen in ``docs/modules/tracking.md``).
DEFAULT_REANCHOR_RATIO = 4.0

StepStatus = Literal["accepted", "rejected", "pending", "coasted"]


@dataclass(frozen=True)
class RegistrationEstimate:
    """A rigid transform between two clouds, ``cloud_b ~ rotation @ cloud_a + translation``, with the
    fields the tracker reads from any estimator's result."""

    rotation: np.ndarray
    translation: np.ndarray
    fitness: float = 1.0
    source: str = "truth"
    network_calls: int = 0
    #: ``(3, 3)`` information of the fit about its rotation (``rotation_information_weighting``), if known
    rotation_information: np.ndarray | None = None


class GroundTruthEstimator:
    """The ``"true"`` rotation source as an estimator: the simulator's motion between the times the two
    scans were taken, times a random rotation of ``noise_deg`` degrees.

    The scans carry no time stamp, so whoever takes them records it with :meth:`stamp`; the estimator
    looks both clouds up by identity. It isolates prediction and policy from perception.

    :param noise_deg: angle (deg) of the random rotation multiplied onto every estimate.
    """

    def __init__(self, noise_deg: float = 0.0) -> None:
        if not (np.isfinite(noise_deg) and noise_deg >= 0):
            raise ValueError(f"noise_deg must be >= 0, got {noise_deg!r}")
        self.noise = np.deg2rad(float(noise_deg))
        self._motion: Callable[[float, float], np.ndarray] | None = None
        self._center = np.zeros(3)
        self._rng = np.random.default_rng()
        self._times: dict[int, tuple[np.ndarray, float]] = {}

    def bind(
        self,
        relative_rotation: Callable[[float, float], np.ndarray],
        center: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Start an episode: the object's ``relative_rotation(t0, t1)`` and its fixed centre."""
        self._motion = relative_rotation
        self._center = validate_vector(center, "center").copy()
        self._rng = rng if rng is not None else np.random.default_rng()
        self._times.clear()

    def stamp(self, cloud: np.ndarray, t: float) -> None:
        """Record that ``cloud`` was scanned at time ``t`` (s)."""
        self._times[id(cloud)] = (cloud, float(t))  # the reference keeps the id from being reused
        if len(self._times) > 4096:  # an episode is 200 scans; keep memory bounded on long runs
            for key in list(self._times)[:2048]:
                del self._times[key]

    def stamp_derived(self, derived: np.ndarray, source: np.ndarray) -> None:
        """Give ``derived`` (a thinned copy of ``source``) ``source``'s time, if ``source`` was stamped."""
        entry = self._times.get(id(source))
        if entry is not None and entry[0] is source:
            self.stamp(derived, entry[1])

    def _time_of(self, cloud: np.ndarray, name: str) -> float:
        entry = self._times.get(id(cloud))
        if entry is None or entry[0] is not cloud:
            raise ValueError(f"{name} was not stamped: call GroundTruthEstimator.stamp(cloud, t) first")
        return entry[1]

    def estimate(
        self, cloud_a: np.ndarray, cloud_b: np.ndarray, init: np.ndarray | None = None, viewpoint: Any = None
    ) -> RegistrationEstimate:
        """The true rotation from the time of ``cloud_a`` to that of ``cloud_b`` (``init`` and
        ``viewpoint`` are ignored), with noise; the translation follows about the true centre."""
        if self._motion is None:
            raise RuntimeError("GroundTruthEstimator.bind(relative_rotation, center) must be called first")
        rotation = self._motion(self._time_of(cloud_a, "cloud_a"), self._time_of(cloud_b, "cloud_b"))
        if self.noise > 0:
            direction = self._rng.normal(size=3)
            rotation = exp_map(direction / np.linalg.norm(direction) * self.noise) @ rotation
        return RegistrationEstimate(rotation, (np.eye(3) - rotation) @ self._center)

    def relative_rotation(self, cloud_a: np.ndarray, cloud_b: np.ndarray, init: Any = None) -> np.ndarray:
        """:meth:`estimate`'s rotation."""
        return self.estimate(cloud_a, cloud_b, init).rotation


@dataclass(frozen=True)
class TrackerStep:
    """What one :meth:`TargetTracker.update` did.

    :ivar status: ``"accepted"`` (fused), ``"rejected"`` (a poor fit, the gate, or the consensus),
        ``"pending"`` (held back until the first estimates agree), ``"coasted"`` (no estimate: a
        dropout or an estimator error).
    :ivar reason: why an estimate was rejected or missing (``""`` when accepted or pending).
    :ivar source: where the estimate came from (the estimator's ``source``: ``"icp"``, ``"network"``,
        ``"truth"``; ``""`` without one).
    :ivar fitness: the registration's fitness (NaN without an estimate).
    :ivar network_calls: network evaluations this step.
    :ivar predicted_targets: (k, 3) target points ``horizon_steps`` ahead (the designated points
        until the spin is accepted).
    :ivar keyframe: index of the keyframe registered against (-1 without an estimate).
    """

    status: StepStatus
    reason: str
    source: str
    fitness: float
    network_calls: int
    predicted_targets: np.ndarray
    keyframe: int = -1


@dataclass(eq=False)  # keyframes are compared by identity
class _Keyframe:
    cloud: np.ndarray
    orientation: np.ndarray  #: rotation of the object from the reset to this scan
    uses: int = field(default=0)
    #: Whether the orientation is pinned to the first scan: the first keyframe, and the keyframes of a
    #: chain whose loop was closed. Keyframes added since (an *open* chain) carry the chain's drift.
    anchored: bool = False
    sequence: int = 0  #: order of creation (the first keyframe is 0)
    time: float = 0.0  #: when the scan was taken (s, the clock of :meth:`TargetTracker.update`)
    #: The orientation as the chain gave it, before any projection on the spin axis
    #: (``TargetTracker(axis_keyframes=True)``); the projection starts from it each step.
    chain_orientation: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.chain_orientation is None:
            self.chain_orientation = self.orientation.copy()


@dataclass(frozen=True)
class _LoopCandidate:
    """A scan registered well against an anchored keyframe (the nearest) and an open one."""

    anchor: _Keyframe
    anchor_result: Any
    open_key: _Keyframe
    open_result: Any


def _angle(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    return float(np.linalg.norm(log_map(rotation_a.T @ rotation_b)))


class TargetTracker:
    """Scans in, predicted target points out: estimator, keyframes, spin centre, predictor and gate.

    See the module docstring for what each part does.

    :param estimator: any object with ``estimate(cloud_a, cloud_b, init=None, viewpoint=None)`` (see
        the module docstring). One that knows scans by identity (as :class:`GroundTruthEstimator` does)
        also offers ``stamp_derived(derived, source)``, which the tracker calls for each scan it thins
        (``voxel_size``).
    :param dt: control cycle (s): one :meth:`update` per step.
    :param horizon_steps: steps ahead the targets are predicted.
    :param method: the predictor's method, ``"spin"`` or ``"ekf"``.
    :param center: a known spin centre (3,), e.g. the simulator's; ``None`` estimates it from the
        registrations' transforms, starting from the first scan's centroid.
    :param predictor_kwargs: extra :class:`~sb3_cher.tracking.TargetPredictor` arguments (gate,
        consensus, noise covariances).
    :param min_points: scans with fewer points are dropouts.
    :param min_fitness: a registration matching fewer than this share of the keyframe's points is
        rejected (the filters coast).
    :param keyframe_fitness: an accepted scan whose fit is below this becomes a new keyframe.
    :param keyframe_spacing_deg: an accepted scan farther than this (deg) from every keyframe becomes a
        new keyframe too: the satellite's bus and plates are nearly symmetric under quarter turns, so
        a registration across more than about 45 deg can fit a symmetric copy as well as the truth
        (measured: 87 deg off with fitness 0.99 against a keyframe 60 deg away), and the fit alone
        would never ask for a new keyframe.
    :param keyframe_deviation_deg: only an estimate within this (deg) of the predicted rotation may
        become a keyframe (a keyframe passes its error on to every later scan registered against it:
        measured on the demo's episode, one 5.7 deg estimate after a face-on view of a plate became a
        keyframe and came back once a turn).
    :param reacquire_after: dropped scans in a row after which the prediction no longer starts ICP and
        the estimator's global estimate (``init=None``) is asked for.
    :param max_keyframes: keyframes kept (the first is never dropped).
    :param global_estimator: what re-acquisition asks for a global estimate (``init=None``); default
        ``estimator``. For the shipped hybrid, a network-first twin
        (``PoseEstimator(method="hybrid", model=..., cascade_fitness=None)``) makes it the network's.
    :param local_estimator: what registers a scan from the prediction once the spin is accepted;
        default ``estimator``. A prediction within a degree or two of the truth is what ICP needs, so
        an ICP-only twin (``PoseEstimator(method="symmetric_icp")``) spares the network calls whose
        global estimates on partial views are less accurate than ICP from the prediction.
    :param candidate_keyframes: keyframes registered each step once the spin is accepted (the nearest
        to the predicted orientation first). The estimate kept is the best fit among those within the
        predictor's gate: a view dominated by one face (a plate seen face-on) lets ICP slide against
        one keyframe while another one still pins it down (measured on a development episode: 34 deg
        off with fitness 0.84 against the nearest keyframe, 0.2 deg off against the first). Only
        keyframes are references: registering the last accepted scan as well, when no keyframe fit
        was within the gate, kept a wrong state alive (it agrees with the prediction it was fused
        into; measured on the demo's satellite at +1.774 rad/s, seed 0: 12.8 deg orientation error
        with it, 0.85 deg without).
    :param loop_closure: close the keyframe chain's loop. Each keyframe's orientation is the filter's
        when it was added, so along a turn the keyframes' errors add up (a random walk plus ICP's bias
        on partial views). When a scan registers well (fitness >= ``keyframe_fitness``, inside the
        gate) against an anchored keyframe that is the nearest to the prediction *and* against
        the open chain's newest keyframe (within twice ``keyframe_spacing_deg`` of the prediction), the
        two implied orientations of the scan differ by the open chain's drift; once the
        last ``loop_measurements`` such measurements agree on it, it is spread over the open chain in order of
        creation (the newest keyframe gets all of it, the chain's first a share), as the first-order
        solution of a one-loop pose graph, and the chain becomes anchored. Off by default: on the
        tracking experiment's evaluation seeds (5 per speed, 2026-12-15, one measurement per closure)
        it took the worst seed at 3 rad/s from 0.057 to 0.045 m, but one 2 rad/s episode from 0.024
        to 0.054 m: there the two registrations, across 20-40 deg of partial views, disagreed by about
        4 deg while the chain was within 1 deg, and requiring three agreeing measurements did not stop
        it (the error was systematic); see ``docs/modules/tracking.md``.
    :param loop_measurements: measurements of the loop's drift (scans fitting both keyframes, for the
        same open keyframe) that must agree before it is closed; their mean is spread.
    :param loop_tolerance_deg: the most (deg) any of those measurements may differ from their mean.
    :param axis_keyframes: keep every keyframe's orientation on the spin model: a rotation about the
        estimated spin axis (the nearest one, :func:`~sb3_cher.common.so3.nearest_rotation_about`),
        projected again every step from its chain orientation as the axis estimate (:meth:`chain_axis`)
        improves. An object spinning about a fixed axis only ever takes such orientations, and a
        keyframe's error off that axis is most of what the chain adds up along a turn (measured on a
        development episode at 3 rad/s: keyframes 0.8-2.5 deg off the axis, 0.1-0.9 deg along it).
        What is left is the axis estimate's error ``a`` (0.02-0.7 deg on the development episodes),
        which moves an orientation turned by ``theta`` about ``2 sin(theta / 2) a``. On by default:
        on the development seeds (300-304 at 1, 2 and 3 rad/s) it took the worst seed from 0.094 to
        0.027 m at 2 rad/s and from 0.048 to 0.037 m at 3 rad/s and left it at 0.040 m at 1 rad/s
        (``docs/modules/tracking.md``). Wrong for an object whose axis moves (nutation): turn it off.
    :param axis_keyframes_after_deg: the object's estimated turn since :meth:`reset` (deg) before the
        axis estimate is trusted for that: with an axis ``a`` off, the projection moves an orientation
        turned by ``theta`` about ``2 sin(theta / 2) a``.
    :param orientation_drift_deg: filter the orientation (the predictor's ``orientation_noise``, here
        in deg per step): each accepted estimate is fused with the spin model's prediction, weighted
        by its fit, instead of replacing it, and keyframes take the filtered orientation. ``None`` (the
        default): no fixed term (the filter's step noise is ``orientation_drift_share``'s). Off
        because it did not help on the development seeds (300-304, 2026-12-15;
        ``docs/modules/tracking.md``): with 0.1 deg the mean over the seeds went 0.023 -> 0.024 m at
        2 rad/s and 0.030 -> 0.033 m at 3 rad/s (before the centre's information weighting), 0.028 ->
        0.034 m at 3 rad/s with it.
    :param orientation_drift_share: filter the orientation with a per-step departure that is this share
        of the step's rotation (the predictor's ``orientation_noise_share``; with
        ``orientation_drift_deg`` the two add): 0.07 (the default) is 0.1 deg a step at 0.5 rad/s and
        0.6 deg at 3 rad/s; ``None``: no such term (with ``orientation_drift_deg=None`` too, each
        accepted estimate is the orientation). It carries the orientation through a stretch of poor
        fits that the raw chain accepts a few degrees off and drifts on (one 0.5 rad/s episode: 0.531 ->
        0.017 m). Alone (without ``orientation_rate_uncertainty``) it lost seed 7001 at 0.5, 1.0, 2.5
        and 3.0 rad/s (0.058-0.453 m): right after the spin is accepted its rate is still off, the
        filter trusts the spin model over the estimates, and the spin filter, fed the steps between
        filtered orientations, takes the drift as the rate (``docs/modules/tracking.md``).
    :param orientation_rate_uncertainty: add the spin filter's own rate uncertainty to the
        orientation filter's step noise (the predictor's ``orientation_rate_uncertainty``), so the filter
        follows the estimates while the rate is still uncertain and trusts the spin model once it is
        known; used only when the orientation is filtered. On by default with
        ``orientation_drift_share=0.07``: chosen on the development seeds 300-304 (0.5 and 3.0 rad/s,
        no worse), six episodes that either part alone lost (all within 0.031 m) and the seed set
        9000-9004 (worst seed 0.030 m, 0.049 m without the filter); evaluated on other sets in
        ``docs/modules/tracking.md``.
    :param estimate_std_deg: standard deviation (deg) given to an estimate that matched every point
        (fitness 1); one of fitness ``f`` gets ``estimate_std_deg / f**2``, so the few poor fits of a
        view the keyframes do not cover yet move the orientation little.
    :param center_information: weight each transform given to the centre estimate by its registration's
        information about the translation (``PoseEstimate.translation_information``, asked of estimators
        whose ``estimate`` takes ``information``): a view dominated by one face fixes the translation
        along the face's normal only, and along the face ICP keeps the translation it started from, the
        prediction about the centre estimate, so unweighted those directions echo the estimate back and a
        first centroid far off the centre confirms itself (measured on one 0.5 rad/s episode: the
        centre 306 mm off the axis at 0.85 s and 16 mm at the end unweighted, 1 mm from 1.1 s on
        weighted). ``False``: every direction alike (the code before 2026-12-15's session 9). See
        ``docs/modules/tracking.md`` for the development seeds.
    :param center_on_axis: give the centre estimate each registration's rotation as the nearest
        rotation about the chain's spin axis (:meth:`chain_axis`), its translation moved to match
        (``t = (I - R) c`` then has the axis exactly in the null space of ``I - R``, so the
        unobservable axial part, held at the first scan's centroid, cannot leak into the part that
        matters). Off: worse on the development seeds (300-302, 2026-12-15: 0.5 rad/s worst seed
        0.020 -> 0.026 m, 3.0 rad/s 0.032 -> 0.035 m; ``docs/modules/tracking.md``).
    :param voxel_size: thin every scan to one point per cube of this side (m) before anything else
        (:func:`~sb3_cher.perception.preprocess.voxel_thin`), the first scan (keyframe and first
        centroid) included; ``None``: use the scans as they come. A scanner's returns per unit of
        surface grow as the range shrinks, so a part a few centimetres from the sensor (an antenna tip
        at the start of some episodes held 67-89 % of the first scan's returns) outweighs the rest of
        the object in every registration against that scan, and its rotation about the spin axis is
        barely constrained. The default, 1 cm, is the tracking LiDAR's ray spacing at 0.3 m
        (``TRACKING_LIDAR``: 2000 rays over 100 x 70 deg, 1.9 deg apart), so only surface nearer than
        the object's usual range loses points. Chosen on the development seeds 300-304 (no worse: worst
        seed per speed within 0.005 m of the unthinned scans, 0.026 against 0.036 m at worst) and the
        episodes it was meant for (seeds 10001 at 3.0, 13001 at 1.0 and 2.5, 2003 at 0.5 rad/s: 0.99 /
        0.059 / 0.80 / 0.38 m -> 0.027 / 0.020 / 0.024 / 0.012 m; seed 10002, whose first scan holds 89 %
        of its returns within 0.1 m, still misses at 1.0 and 2.0-3.0 rad/s); sets 1000, 6000 and 7000 screened
        with it (0 of 90 episodes over 0.05 m); evaluated on other sets in ``docs/modules/tracking.md``.
    :param center_gate: keep a transform out of the centre estimate when its residual against the
        current centre, ``|t - (I - R) c|``, exceeds this (m), once the estimate holds
        ``center_gate_after`` transforms (before that the first centroid, up to 0.15 m off the centre,
        makes large residuals right); ``None``: no gate. One registration whose rotation was right and
        translation 0.16 m off (fit 0.63, just over ``keyframe_fitness``) moved the centre from 2 to
        161 mm off the axis (seed 4002 at 2.5 rad/s with the voxel grid: 0.112 m; with the gate:
        0.020 m). The default, 0.1 m, is about twice the largest residual of any transform on four
        development episodes (57 mm, the first transforms included); on the development seeds 300-304
        (every speed) it kept out one transform in 30 episodes (seed 300 at 0.5 rad/s 0.024 -> 0.026 m,
        the other 29 equal to the digit). Evaluated on the seed sets in ``docs/modules/tracking.md``.
    :param center_gate_after: transforms the centre estimate must hold before ``center_gate`` applies.
        The transforms kept out are counted in :attr:`center_gated`.
    :param reanchor_ratio: before the spin is accepted, a scan whose rotational information (the trace
        of the estimator's ``rotation_information(scan)``, the scan matched to itself) is at least this
        many times the anchor's replaces it as the first keyframe, the *anchor* (the estimates held back
        so far are dropped, the centre estimate restarts from the new scan's centroid, and the anchor's
        orientation since the reset is carried back on the consensus rate:
        :meth:`~sb3_cher.tracking.TargetPredictor.move_reference`). A first scan that is mostly an
        antenna tip a few centimetres from the sensor pins the rotation about the tip's axis barely at
        all: every registration against it underestimates the turn, and the first estimates agree on a
        wrong rate (measured on one episode at 2 rad/s: a consensus at 1.16 rad/s and a 180 deg
        orientation error). ``None``, or an estimator without ``rotation_information``: the first scan
        stays the anchor. Replacements are counted in :attr:`reanchors`.
    :param keyframe_model_deg: an accepted scan may become a keyframe only within this (deg) of the
        orientation the spin model gives it from the keyframe it was registered against (that
        keyframe's orientation carried to now on the spin filter's motion); ``None``: no such check.
        ``keyframe_deviation_deg`` compares the estimate with the filter's prediction, which follows a
        run of registrations that slide on a view poorly constrained about the spin axis (one degree
        a step), so the next keyframe can take the slid state and pass it on to every later keyframe
        (measured on one fresh episode at 1.5 rad/s: 5.5 deg; 0.055 m, 0.026 m with the check at
        2 deg, the keyframe deviation's own limit). Off by default: on the development seeds 300-304 it
        never refuses a keyframe, and on 14 seed sets it improved the four episodes where it refused one
        but broke another: seed 1001 at 2 rad/s, whose early keyframe was itself 5.5 deg off, so the
        model from it refused good candidates 19 times (0.022 -> 0.130 m; ``docs/modules/tracking.md``).
        Refusals are counted in :attr:`keyframes_refused`.
    :param keyframe_model_span_deg: the check applies only to a reference keyframe less than this (deg)
        of turn back: over longer spans the spin filter's axis error moves the model by up to twice
        its own size (measured: with no limit, one 3 rad/s episode 0.061 -> 0.069 m).
    :param rotation_information_weighting: give the orientation filter each estimate's uncertainty as a
        covariance shaped by its registration's rotation information (``rotation_information`` of the
        result, asked of estimators whose ``estimate`` takes ``information``): the same precision
        ``(fitness**2 / estimate_std_deg)**2`` on average over the directions, spread over them by the
        information's eigenvalues relative to their mean, so a registration on a view that barely pins
        one direction moves the orientation little along it. Without it such registrations pull the
        orientation and the spin filter with them (measured on a fresh episode at 0.5 rad/s, seed
        33002: registrations 2-14 deg off along a direction with an information eigenvalue of 1
        against 150-400 for the others, the orientation 5 deg off for most of the episode and 0.102 m;
        0.014 m with it). Results without ``rotation_information`` (the network's, the ground truth's)
        keep the scalar std. The default since 2026-12-25 (session 16): on the development seeds
        300-304 the mean over the 30 episodes 0.0207 -> 0.0193 m, worst seed per speed 0.026 / 0.022
        / 0.020 / 0.027 / 0.026 / 0.032 -> 0.020 / 0.016 / 0.021 / 0.021 / 0.031 / 0.030 m; fresh sets
        in ``docs/modules/tracking.md``. ``False``: the scalar std for every estimate (the code before).
    :param min_information_share: floor of an information eigenvalue relative to their mean (a
        direction with none at all gets ``1 / min_information_share`` times the isotropic variance).
    """

    def __init__(
        self,
        estimator: Any,
        dt: float,
        horizon_steps: int = 1,
        method: str = "spin",
        center: np.ndarray | None = None,
        predictor_kwargs: dict[str, Any] | None = None,
        min_points: int = MIN_SCAN_POINTS,
        min_fitness: float = 0.3,
        keyframe_fitness: float = 0.6,
        keyframe_spacing_deg: float = 20.0,
        keyframe_deviation_deg: float = 2.0,
        reacquire_after: int = 3,
        max_keyframes: int = 64,
        global_estimator: Any = None,
        local_estimator: Any = None,
        candidate_keyframes: int = 2,
        loop_closure: bool = False,
        loop_measurements: int = 3,
        loop_tolerance_deg: float = 1.0,
        axis_keyframes: bool = True,
        axis_keyframes_after_deg: float = 90.0,
        orientation_drift_deg: float | None = None,
        orientation_drift_share: float | None = 0.07,
        orientation_rate_uncertainty: bool = True,
        estimate_std_deg: float = 0.5,
        center_on_axis: bool = False,
        center_information: bool = True,
        voxel_size: float | None = DEFAULT_VOXEL_SIZE,
        center_gate: float | None = DEFAULT_CENTER_GATE,
        center_gate_after: int = 5,
        reanchor_ratio: float | None = DEFAULT_REANCHOR_RATIO,
        keyframe_model_deg: float | None = None,
        keyframe_model_span_deg: float = 360.0,
        rotation_information_weighting: bool = True,
        min_information_share: float = 1e-4,
    ) -> None:
        if not callable(getattr(estimator, "estimate", None)):
            raise TypeError(
                "estimator must have an estimate(cloud_a, cloud_b, init=None, viewpoint=None) method, "
                f"got {type(estimator).__name__}"
            )
        if method not in PREDICTION_METHODS:
            raise ValueError(f"unknown method {method!r}; valid choices: {PREDICTION_METHODS}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if int(min_points) != min_points or min_points < 3:
            raise ValueError(f"min_points must be an integer >= 3, got {min_points!r}")
        for name, value in (("min_fitness", min_fitness), ("keyframe_fitness", keyframe_fitness)):
            if not (np.isfinite(value) and 0 <= value <= 1):
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if int(reacquire_after) != reacquire_after or reacquire_after < 1:
            raise ValueError(f"reacquire_after must be a positive integer, got {reacquire_after!r}")
        if int(max_keyframes) != max_keyframes or max_keyframes < 1:
            raise ValueError(f"max_keyframes must be a positive integer, got {max_keyframes!r}")
        self.estimator = estimator
        if global_estimator is not None and not callable(getattr(global_estimator, "estimate", None)):
            raise TypeError(
                f"global_estimator must have an estimate method, got {type(global_estimator).__name__}"
            )
        self.global_estimator = estimator if global_estimator is None else global_estimator
        if local_estimator is not None and not callable(getattr(local_estimator, "estimate", None)):
            raise TypeError(
                f"local_estimator must have an estimate method, got {type(local_estimator).__name__}"
            )
        self.local_estimator = estimator if local_estimator is None else local_estimator
        if int(candidate_keyframes) != candidate_keyframes or candidate_keyframes < 1:
            raise ValueError(f"candidate_keyframes must be a positive integer, got {candidate_keyframes!r}")
        self.candidate_keyframes = int(candidate_keyframes)
        if not isinstance(loop_closure, (bool, np.bool_)):
            raise TypeError(f"loop_closure must be a bool, got {loop_closure!r}")
        self.loop_closure = bool(loop_closure)
        if int(loop_measurements) != loop_measurements or loop_measurements < 1:
            raise ValueError(f"loop_measurements must be a positive integer, got {loop_measurements!r}")
        self.loop_measurements = int(loop_measurements)
        if not (np.isfinite(loop_tolerance_deg) and loop_tolerance_deg > 0):
            raise ValueError(f"loop_tolerance_deg must be > 0, got {loop_tolerance_deg!r}")
        self.loop_tolerance_deg = float(loop_tolerance_deg)
        if not isinstance(axis_keyframes, (bool, np.bool_)):
            raise TypeError(f"axis_keyframes must be a bool, got {axis_keyframes!r}")
        self.axis_keyframes = bool(axis_keyframes)
        if not (np.isfinite(axis_keyframes_after_deg) and axis_keyframes_after_deg >= 0):
            raise ValueError(f"axis_keyframes_after_deg must be >= 0, got {axis_keyframes_after_deg!r}")
        self.axis_keyframes_after = np.deg2rad(float(axis_keyframes_after_deg))
        if orientation_drift_deg is not None and not (
            np.isfinite(orientation_drift_deg) and orientation_drift_deg > 0
        ):
            raise ValueError(f"orientation_drift_deg must be > 0 or None, got {orientation_drift_deg!r}")
        if not (np.isfinite(estimate_std_deg) and estimate_std_deg > 0):
            raise ValueError(f"estimate_std_deg must be > 0, got {estimate_std_deg!r}")
        self.estimate_std = np.deg2rad(float(estimate_std_deg))
        if not isinstance(center_on_axis, (bool, np.bool_)):
            raise TypeError(f"center_on_axis must be a bool, got {center_on_axis!r}")
        self.center_on_axis = bool(center_on_axis)
        if not isinstance(center_information, (bool, np.bool_)):
            raise TypeError(f"center_information must be a bool, got {center_information!r}")
        self.center_information = bool(center_information)
        if not isinstance(rotation_information_weighting, (bool, np.bool_)):
            raise TypeError(
                f"rotation_information_weighting must be a bool, got {rotation_information_weighting!r}"
            )
        self.rotation_information_weighting = bool(rotation_information_weighting)
        if not (np.isfinite(min_information_share) and 0 < min_information_share <= 1):
            raise ValueError(f"min_information_share must be in (0, 1], got {min_information_share!r}")
        self.min_information_share = float(min_information_share)
        if voxel_size is not None and not validate_real(voxel_size, "voxel_size (or None)", " of m") > 0:
            raise ValueError(f"voxel_size must be a positive number of metres or None, got {voxel_size!r}")
        self.voxel_size = None if voxel_size is None else float(voxel_size)
        if center_gate is not None and not validate_real(center_gate, "center_gate (or None)", " of m") > 0:
            raise ValueError(f"center_gate must be a positive number of metres or None, got {center_gate!r}")
        self.center_gate = None if center_gate is None else float(center_gate)
        if (
            isinstance(center_gate_after, bool)
            or not isinstance(center_gate_after, (int, np.integer))
            or center_gate_after < 0
        ):
            raise ValueError(f"center_gate_after must be an integer >= 0, got {center_gate_after!r}")
        self.center_gate_after = int(center_gate_after)
        if reanchor_ratio is not None and not validate_real(reanchor_ratio, "reanchor_ratio (or None)") > 1:
            raise ValueError(f"reanchor_ratio must be a number > 1 or None, got {reanchor_ratio!r}")
        self.reanchor_ratio = None if reanchor_ratio is None else float(reanchor_ratio)
        if keyframe_model_deg is not None and not validate_real(keyframe_model_deg, "keyframe_model_deg") > 0:
            raise ValueError(f"keyframe_model_deg must be > 0 or None, got {keyframe_model_deg!r}")
        self.keyframe_model_deg = None if keyframe_model_deg is None else float(keyframe_model_deg)
        if not validate_real(keyframe_model_span_deg, "keyframe_model_span_deg") > 0:
            raise ValueError(f"keyframe_model_span_deg must be > 0, got {keyframe_model_span_deg!r}")
        self.keyframe_model_span = np.deg2rad(float(keyframe_model_span_deg))
        self.dt = float(dt)
        self.known_center = None if center is None else validate_vector(center, "center").copy()
        self.min_points = int(min_points)
        self.min_fitness = float(min_fitness)
        self.keyframe_fitness = float(keyframe_fitness)
        if not (np.isfinite(keyframe_spacing_deg) and 0 < keyframe_spacing_deg < 180):
            raise ValueError(f"keyframe_spacing_deg must be in (0, 180), got {keyframe_spacing_deg!r}")
        self.keyframe_spacing = np.deg2rad(float(keyframe_spacing_deg))
        if not (np.isfinite(keyframe_deviation_deg) and keyframe_deviation_deg > 0):
            raise ValueError(f"keyframe_deviation_deg must be > 0, got {keyframe_deviation_deg!r}")
        self.keyframe_deviation_deg = float(keyframe_deviation_deg)
        self.reacquire_after = int(reacquire_after)
        self.max_keyframes = int(max_keyframes)
        # Built now, so that bad predictor settings fail at construction, not at the first scan.
        predictor_kwargs = dict(predictor_kwargs or {})
        if orientation_drift_deg is not None:
            predictor_kwargs.setdefault("orientation_noise", np.deg2rad(float(orientation_drift_deg)))
        if orientation_drift_share is not None:
            if not (np.isfinite(orientation_drift_share) and orientation_drift_share > 0):
                raise ValueError(
                    f"orientation_drift_share must be > 0 or None, got {orientation_drift_share!r}"
                )
            predictor_kwargs.setdefault("orientation_noise_share", float(orientation_drift_share))
        if not isinstance(orientation_rate_uncertainty, (bool, np.bool_)):
            raise TypeError(
                f"orientation_rate_uncertainty must be a bool, got {orientation_rate_uncertainty!r}"
            )
        filtered = any(
            predictor_kwargs.get(k) is not None for k in ("orientation_noise", "orientation_noise_share")
        )
        if orientation_rate_uncertainty and filtered:
            predictor_kwargs.setdefault("orientation_rate_uncertainty", True)
        self.predictor = TargetPredictor(self.dt, horizon_steps, method, **predictor_kwargs)
        self._targets0: np.ndarray | None = None

    # ------------------------------------------------------------------ set-up
    def reset(
        self,
        scan: np.ndarray,
        target_points: np.ndarray,
        t: float = 0.0,
        viewpoint: np.ndarray | None = None,
    ) -> None:
        """Start tracking: the first scan (the first keyframe) and the target points designated on it.

        :param scan: (N, 3) or (N, 6) cloud of the object at time ``t`` (world frame).
        :param target_points: (k, 3) target points at time ``t`` (world frame).
        :param viewpoint: (3,) sensor position, passed to the estimator (orients estimated normals).
        :raises ValueError: if the scan has fewer than ``min_points`` points or bad shapes.
        """
        scan = self._check_scan(scan, "scan")
        if scan is None:
            raise ValueError(f"the first scan needs at least {self.min_points} points to start tracking")
        self._targets0 = validate_points(target_points, "target_points").copy()
        self._time = float(t)
        self._center_estimator = TransformCenterEstimator(scan[:, :3].mean(axis=0))
        self.predictor.reset(self._targets0, self.center)
        self.reanchors = 0  # first keyframes replaced by a scan that pins the rotation better
        self._reference_step = 0  # the predictor's step of the anchor's scan
        self._set_anchor(scan, self._rotation_information(scan, viewpoint))
        self._keyframe_sequence = 0
        self._loop_candidate: _LoopCandidate | None = None
        self._loop_drifts: list[tuple[_Keyframe, np.ndarray]] = []
        self.network_calls = 0
        self.registrations = 0
        self.icp_estimates = 0
        self.network_estimates = 0
        self.other_estimates = 0
        self.rejected = 0
        self.dropouts = 0
        self.failed_estimates = 0
        self.keyframes_added = 0
        self.loop_closures = 0
        self.center_gated = 0  # transforms kept out of the centre estimate by ``center_gate``
        self.keyframes_refused = 0  # keyframes refused by ``keyframe_model_deg``
        self._chain_turn = np.zeros(3)  # the summed steps between the chain's orientations
        self._last_chain_orientation: np.ndarray | None = None

    def _set_anchor(self, scan: np.ndarray, information: float | None) -> None:
        """Make ``scan`` (taken now) the only keyframe, the anchor of the chain."""
        self._keyframes = [_Keyframe(scan, np.eye(3), anchored=True, time=self._time)]
        self._anchor_information = information
        self._last_keyframe = 0
        self._provisional: tuple[int, np.ndarray] | None = None  # the last held-back estimate

    def _rotation_information(self, scan: np.ndarray, viewpoint: np.ndarray | None) -> float | None:
        """The trace of the estimator's ``rotation_information(scan)``, 0 for a scan it refuses as
        degenerate (``None`` if it has none, or without ``reanchor_ratio``)."""
        information = getattr(self.estimator, "rotation_information", None)
        if self.reanchor_ratio is None or not callable(information):
            return None
        try:
            return float(np.trace(information(scan, viewpoint=viewpoint)))
        except ValueError:  # a degenerate scan (collinear, coplanar) pins no rotation
            return 0.0

    def _reanchor(self, cloud: np.ndarray, viewpoint: np.ndarray | None) -> TrackerStep | None:
        """Before the spin is accepted: make ``cloud`` the anchor if it pins the rotation
        ``reanchor_ratio`` times better than the anchor (the step then coasts), else ``None``."""
        if self.predictor.ready or self._anchor_information is None:
            return None
        information = self._rotation_information(cloud, viewpoint)
        if information is None or not information > self.reanchor_ratio * self._anchor_information:
            return None
        self.predictor.coast()
        self.predictor.move_reference()
        self._reference_step = self.predictor.steps
        # The first centroid is where the centre estimate starts (its axial part stays there): the
        # better view's is the better guess.
        self._center_estimator = TransformCenterEstimator(cloud[:, :3].mean(axis=0))
        self.predictor.update_center(self._center_estimator.center)
        previous = self._anchor_information
        self._set_anchor(cloud, information)
        self.reanchors += 1
        reason = f"re-anchored: rotational information {information:.0f} against the anchor's {previous:.0f}"
        return self._step("coasted", reason, "", float("nan"), 0, 0)

    def _check_scan(self, scan: np.ndarray | None, name: str) -> np.ndarray | None:
        """The scan as a float array, or ``None`` for a dropout (too few points)."""
        if scan is None:
            return None
        cloud = np.asarray(scan)
        if cloud.ndim != 2 or cloud.shape[1] not in (3, 6):
            raise ValueError(f"{name} must have shape (N, 3) or (N, 6), got {cloud.shape}")
        if len(cloud) < self.min_points:
            return None
        if not np.all(np.isfinite(cloud)):
            raise ValueError(f"{name} contains NaN or inf")
        if self.voxel_size is not None:
            thinned = voxel_thin(cloud, self.voxel_size)
            if len(thinned) == len(cloud):  # no two points in one cube: nothing to thin
                return cloud
            if len(thinned) < self.min_points:
                return None
            # An estimator that looks scans up by identity (the ground truth) learns the copy's origin.
            estimators = {id(e): e for e in (self.estimator, self.global_estimator, self.local_estimator)}
            for estimator in estimators.values():
                stamp_derived = getattr(estimator, "stamp_derived", None)
                if callable(stamp_derived):
                    stamp_derived(thinned, scan)
            return thinned
        return cloud

    # ----------------------------------------------------------------- queries
    @property
    def center(self) -> np.ndarray:
        """The spin centre in use (the known one, or the current estimate)."""
        if self.known_center is not None:
            return self.known_center.copy()
        return self._center_estimator.center

    @property
    def ready(self) -> bool:
        """Whether the spin is accepted (before that the targets are not predicted)."""
        return self.predictor.ready

    @property
    def orientation(self) -> np.ndarray:
        """Estimated rotation of the object since :meth:`reset`."""
        return self.predictor.orientation

    @property
    def num_keyframes(self) -> int:
        return len(self._keyframes)

    def predicted_targets(self) -> np.ndarray:
        """(k, 3) target points ``horizon_steps`` ahead (the designated points until the spin is accepted)."""
        if self._targets0 is None:
            raise RuntimeError("TargetTracker.reset(scan, target_points, t) must be called first")
        return self.predictor.predict() if self.predictor.ready else self._targets0.copy()

    def counters(self) -> dict[str, int]:
        """The episode's counts: estimates by source, network calls, rejections, dropouts, keyframes, loop
        closures, moves of the anchor (``reanchor_ratio``) and keyframes refused (``keyframe_model_deg``)."""
        return {
            "network_calls": self.network_calls,
            "registrations": self.registrations,
            "icp_estimates": self.icp_estimates,
            "network_estimates": self.network_estimates,
            "other_estimates": self.other_estimates,
            "rejected": self.rejected,
            "dropouts": self.dropouts,
            "failed_estimates": self.failed_estimates,
            "keyframes": len(self._keyframes),
            "loop_closures": self.loop_closures,
            "reanchors": self.reanchors,
            "keyframes_refused": self.keyframes_refused,
        }

    # ----------------------------------------------------------------- updates
    def update(
        self,
        scan: np.ndarray | None,
        t: float,
        viewpoint: np.ndarray | None = None,
        observed_points: np.ndarray | None = None,
    ) -> TrackerStep:
        """Fuse the scan taken at time ``t`` and predict the targets.

        :param scan: (N, 3) or (N, 6) cloud (world frame); ``None`` or fewer than ``min_points``
            points is a dropout (the filters coast).
        :param t: time of the scan (s), one or more control steps after the previous one (missed
            steps are coasted).
        :param viewpoint: (3,) sensor position, passed to the estimator (orients estimated normals).
        :param observed_points: (k, 3) measured target positions, if any (the paper's Section 7.2
            assumption; by default the targets are never observed after the reset).
        :raises RuntimeError: before :meth:`reset`.
        :raises ValueError: on a scan of a wrong shape, or a time that does not advance.
        """
        if self._targets0 is None:
            raise RuntimeError("TargetTracker.reset(scan, target_points, t) must be called first")
        steps = int(round((float(t) - self._time) / self.dt))
        if steps < 1:
            raise ValueError(f"t must be at least one step (dt = {self.dt}) after {self._time}, got {t}")
        for _ in range(steps - 1):  # steps without a scan
            self.predictor.coast()
        self._time = float(t)
        cloud = self._check_scan(scan, "scan")
        if cloud is None:
            self.dropouts += 1
            count = 0 if scan is None else len(scan)
            return self._coast(f"dropout: the scan has {count} points, fewer than {self.min_points}")

        reanchored = self._reanchor(cloud, viewpoint)
        if reanchored is not None:
            return reanchored
        calls_before = self.network_calls
        self._loop_candidate = None
        if self.axis_keyframes:
            self._project_keyframes()
        try:
            reference, index, result = self._estimate(cloud, viewpoint)
            relative = validate_rotation(result.rotation, "estimated rotation")
            translation = validate_vector(np.asarray(result.translation, dtype=float), "translation")
        except (ValueError, TypeError) as error:  # a failed estimate: coast on the prediction
            self.failed_estimates += 1
            return self._coast(f"estimate failed: {error}")
        calls = self.network_calls - calls_before
        source = str(getattr(result, "source", ""))
        self._count_source(source)
        fitness = float(getattr(result, "fitness", 1.0))
        if fitness < self.min_fitness:
            self.predictor.coast()
            self.rejected += 1
            reason = f"estimate rejected: fitness {fitness:.2f} < {self.min_fitness}"
            return self._step("rejected", reason, source, fitness, calls, index)

        orientation = relative @ reference.orientation
        center = None if self.known_center is None else self.known_center
        outcome = self.predictor.update(
            orientation,
            observed_points=observed_points,
            center=center,
            relative_to="reset",
            **self._estimate_uncertainty(result, self.estimate_std / max(fitness, 0.05) ** 2),
        )
        self._provisional = (self.predictor.steps, orientation) if outcome.status == "pending" else None
        if self._reference_step and self.predictor.ready:
            # The anchor's orientation since the reset, now known on the consensus rate: from here on
            # the chain is relative to the reset, as the predictor is.
            anchor = self._keyframes[0]
            anchor.orientation = self.predictor.reference_orientation
            anchor.chain_orientation = anchor.orientation.copy()
            self._reference_step = 0
        gated = outcome.status == "rejected" and outcome.resolved == (0, 0)
        self.rejected += outcome.resolved[1] + int(gated)  # the consensus's rejections, or the gate's
        if outcome.status == "accepted":
            reference.uses += 1
            # The accepted orientation (filtered, with ``orientation_drift_deg``) on the reference's
            # chain: without the filter this is the registration times the reference's chain orientation.
            chain_orientation = (
                self.predictor.orientation @ reference.orientation.T @ reference.chain_orientation
            )
            if self._last_chain_orientation is not None:
                self._chain_turn += log_map(chain_orientation @ self._last_chain_orientation.T)
            self._last_chain_orientation = chain_orientation
            self._last_keyframe = index
            if self._loop_candidate is not None:
                self._measure_loop(self._loop_candidate)
            # Only well-fitting transforms: a poor fit's translation is as doubtful as its rotation.
            if self.known_center is None and fitness >= self.keyframe_fitness:
                measurement = self._center_measurement(reference, relative, translation)
                if self._center_plausible(*measurement):
                    information = (
                        getattr(result, "translation_information", None) if self.center_information else None
                    )
                    self._center_estimator.add(*measurement, information)
                    self.predictor.update_center(self._center_estimator.center)
            orientation = self.predictor.orientation
            nearest = min(_angle(k.orientation, orientation) for k in self._keyframes)
            # A keyframe passes its error on to every scan registered against it, turn after turn:
            # only estimates close to the prediction become keyframes.
            trusted = not outcome.deviation_deg > self.keyframe_deviation_deg
            if trusted and (fitness < self.keyframe_fitness or nearest > self.keyframe_spacing):
                if self._agrees_with_spin_model(reference, orientation):
                    self._add_keyframe(cloud, orientation, chain_orientation if self.axis_keyframes else None)
        return self._step(outcome.status, outcome.reason, source, fitness, calls, index)

    def _estimate(self, cloud: np.ndarray, viewpoint: np.ndarray | None) -> tuple[_Keyframe, int, Any]:
        """Register the scan: ``(the keyframe, its index, the estimator's result)``.

        Tracking: against the ``candidate_keyframes`` keyframes nearest the predicted orientation, ICP
        from the prediction; the best fit within the gate is kept. Before the spin is accepted:
        against the last keyframe from the estimator's own start (``init=None``). After
        ``reacquire_after`` dropped scans in a row: the global estimate against the last keyframe,
        kept if the gate accepts it (checked against the coasted prediction, which also picks the
        right one of the satellite's nearly symmetric copies), else the tracking registration."""
        predictor = self.predictor
        if not predictor.ready:
            # Before the consensus, the last held-back estimate, carried on at its own rate, starts ICP:
            # at 3 rad/s the scan is 34 deg from the first one after 4 steps, too far for ICP from the
            # identity (measured: a quarter-turn copy won the consensus without this).
            index = self._last_keyframe
            key = self._keyframes[index]
            return (
                key,
                index,
                self._register(self.estimator, key, cloud, self._provisional_guess(), viewpoint),
            )
        predicted = predictor.predicted_orientation(1)
        gate = predictor.gate_deg
        if predictor.consecutive_coasts >= self.reacquire_after:
            index = self._last_keyframe
            key = self._keyframes[index]
            result = self._register(self.global_estimator, key, cloud, None, viewpoint)
            estimated = validate_rotation(result.rotation, "estimated rotation") @ key.orientation
            if gate is None or np.degrees(_angle(estimated, predicted)) <= gate:
                return key, index, result
        order = sorted(
            range(len(self._keyframes)), key=lambda i: _angle(self._keyframes[i].orientation, predicted)
        )
        candidates = [(self._keyframes[i], i) for i in order[: self.candidate_keyframes]]
        return self._best_registration(candidates, cloud, predicted, viewpoint, gate)

    def _best_registration(
        self,
        candidates: list[tuple[_Keyframe, int]],
        cloud: np.ndarray,
        predicted: np.ndarray,
        viewpoint: np.ndarray | None,
        gate: float | None,
    ) -> tuple[_Keyframe, int, Any]:
        """Register ``cloud`` against each candidate keyframe from the prediction: the best fit among
        those within the gate, or the one nearest the prediction when none is (the predictor's gate then
        rejects it)."""
        scored = [self._score(key, index, cloud, predicted, viewpoint, gate) for key, index in candidates]
        if self.loop_closure:
            self._loop_candidate = self._find_loop(scored, cloud, predicted, viewpoint, gate)
        _, _, key, index, result = max(scored, key=lambda item: (item[0], item[1]))
        return key, index, result

    def _score(
        self,
        key: _Keyframe,
        index: int,
        cloud: np.ndarray,
        predicted: np.ndarray,
        viewpoint: np.ndarray | None,
        gate: float | None,
    ) -> tuple[bool, float, _Keyframe, int, Any]:
        """Register ``cloud`` against ``key`` from the prediction: ``(inside the gate and fitting, the
        fitness if so or minus the deviation from the prediction, key, index, result)``."""
        result = self._register(self.local_estimator, key, cloud, predicted @ key.orientation.T, viewpoint)
        estimated = validate_rotation(result.rotation, "estimated rotation") @ key.orientation
        deviation = np.degrees(_angle(estimated, predicted))
        fitness = float(getattr(result, "fitness", 1.0))
        inside = (gate is None or deviation <= gate) and fitness >= self.min_fitness
        return inside, fitness if inside else -deviation, key, index, result

    def _find_loop(
        self,
        scored: list,
        cloud: np.ndarray,
        predicted: np.ndarray,
        viewpoint: np.ndarray | None,
        gate: float | None,
    ) -> _LoopCandidate | None:
        """A loop to close: the candidate nearest the prediction is anchored, and the scan fits both it
        and the open chain's newest keyframe (the chain's end, which carries all of its drift) well
        inside the gate. ``scored`` is in order of nearness to the prediction.

        Only the newest open keyframe closes the loop, and only within twice ``keyframe_spacing_deg``
        of the prediction: another open keyframe among the candidates can be the one just past the
        anchor, registered across 50 deg or more, whose own error then passes for the chain's drift
        (measured on the demo's satellite at 3 rad/s, seed 0: the chain moved from 0.3-1.3 deg to
        2.6-3.0 deg off the truth)."""
        inside, fitness, anchor, _, anchor_result = scored[0]
        if not (anchor.anchored and inside and fitness >= self.keyframe_fitness):
            return None
        open_keys = [k for k in self._keyframes if not k.anchored]
        if not open_keys:
            return None
        newest = max(open_keys, key=lambda k: k.sequence)
        if _angle(newest.orientation, predicted) > 2 * self.keyframe_spacing:
            return None
        entry = next((item for item in scored if item[2] is newest), None)
        if entry is None:  # not among the candidates: one more registration, at the closing step only
            index = next(i for i, k in enumerate(self._keyframes) if k is newest)
            entry = self._score(newest, index, cloud, predicted, viewpoint, gate)
        inside, fitness, _, _, result = entry
        if inside and fitness >= self.keyframe_fitness:
            return _LoopCandidate(anchor, anchor_result, newest, result)
        return None

    def _measure_loop(self, loop: _LoopCandidate) -> None:
        """Keep the drift ``loop`` measures; close the loop once the last ``loop_measurements``
        measurements for the same open keyframe agree within ``loop_tolerance_deg`` (their mean is used).

        A pair of registrations that both fit well inside the gate can still be a few degrees apart,
        and the whole chain takes that error (measured on one of the tracking experiment's episodes,
        2 rad/s: a chain 0.2-1.5 deg off moved to 0.9-4.5 deg). Agreement catches a one-off error, not a
        systematic one: on that episode three agreeing measurements closed the same wrong loop later."""
        relative_open = validate_rotation(loop.open_result.rotation, "estimated rotation")
        through_anchor = validate_rotation(loop.anchor_result.rotation, "estimated rotation") @ (
            loop.anchor.orientation
        )
        # The open keyframe's orientation that makes its registration agree with the anchor's:
        # relative_open @ corrected = through_anchor, written as a correction applied on the left.
        drift = log_map(relative_open.T @ through_anchor @ loop.open_key.orientation.T)
        if self._loop_drifts and self._loop_drifts[0][0] is not loop.open_key:
            self._loop_drifts.clear()
        self._loop_drifts.append((loop.open_key, drift))
        del self._loop_drifts[: -self.loop_measurements]
        if len(self._loop_drifts) < self.loop_measurements:
            return
        drifts = np.array([d for _, d in self._loop_drifts])
        mean = drifts.mean(axis=0)
        if np.degrees(np.max(np.linalg.norm(drifts - mean, axis=1))) <= self.loop_tolerance_deg:
            self._close_loop(loop.open_key, mean)
            self._loop_drifts.clear()

    def _close_loop(self, open_key: _Keyframe, drift: np.ndarray) -> None:
        """Spread the open chain's drift at ``open_key`` (a left correction, rotation vector) over the
        open chain and anchor it."""
        chain = sorted((k for k in self._keyframes if not k.anchored), key=lambda k: k.sequence)
        rank = 1 + chain.index(open_key)
        open_orientation = open_key.orientation.copy()
        for position, key in enumerate(chain, start=1):
            # The first-order solution of the one-loop pose graph with equal links: each link takes an
            # equal part of the loop's error; written on keyframe ``j`` that is the drift, rotated from
            # the open keyframe's frame back to j's, times the share of the links up to j. (Spreading the
            # drift vector itself, unrotated, made the middle of the chain worse: the part of the error
            # off the spin axis turns with the object.)
            share = min(1.0, position / rank)
            to_key = key.orientation @ open_orientation.T
            correction = exp_map(share * (to_key @ drift))
            key.orientation = correction @ key.orientation
            key.chain_orientation = correction @ key.chain_orientation
            key.anchored = True
        self.loop_closures += 1

    def _project_keyframes(self) -> None:
        """Put every keyframe's orientation on the rotations about the estimated spin axis (once the
        object is estimated to have turned ``axis_keyframes_after_deg``)."""
        predictor = self.predictor
        if not predictor.ready or not np.any(self._chain_turn):
            return
        if predictor.spin_rate * predictor.steps * self.dt < self.axis_keyframes_after:
            return
        axis = self.chain_axis()
        for key in self._keyframes:
            key.orientation = nearest_rotation_about(key.chain_orientation, axis)

    def _center_plausible(self, rotation: np.ndarray, translation: np.ndarray) -> bool:
        """Whether a transform (:meth:`_center_measurement`'s) may join the centre estimate: with
        ``center_gate`` set and at least ``center_gate_after`` transforms in it, its residual
        ``|t - (I - R) c|`` against the current centre ``c`` must be within ``center_gate`` (m)."""
        if self.center_gate is None or self._center_estimator.num_transforms < self.center_gate_after:
            return True
        residual = translation - (np.eye(3) - rotation) @ self._center_estimator.center
        if np.linalg.norm(residual) <= self.center_gate:
            return True
        self.center_gated += 1
        return False

    def _center_measurement(
        self, reference: _Keyframe, rotation: np.ndarray, translation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The transform given to the centre estimate: the registration's, or with ``center_on_axis``
        its rotation replaced by the nearest one about the chain's axis and its translation moved to
        match at the reference cloud's centroid ``a`` (``t' = t + (R - R') a``, the translation the
        same matched points imply under ``R'``)."""
        axis = self.chain_axis() if self.center_on_axis else None
        if axis is None:
            return rotation, translation
        on_axis = nearest_rotation_about(rotation, axis)
        return on_axis, translation + (rotation - on_axis) @ reference.cloud[:, :3].mean(axis=0)

    def chain_axis(self) -> np.ndarray | None:
        """The spin axis of the keyframe chain before any projection (``None`` before two accepted
        estimates): the direction of the summed steps between consecutive accepted orientations, each
        the scan's registration times its keyframe's chain orientation. Over whole turns the chain's
        errors cancel in that sum (each turn comes back to the first keyframe), so it is not fed the
        projection's own output; the spin filter is, through the projected keyframes."""
        norm = np.linalg.norm(self._chain_turn)
        return None if norm == 0 else self._chain_turn / norm

    def _provisional_guess(self) -> np.ndarray | None:
        """The rotation since the anchor that the last held-back estimate implies for this step."""
        if self._provisional is None:
            return None
        step, rotation = self._provisional  # the rotation since the anchor's step
        rate = log_map(rotation) / (step - self._reference_step)  # per step
        if np.linalg.norm(rate) > self.predictor.max_step:
            return None
        return exp_map(rate * (self.predictor.steps + 1 - self._reference_step))

    def _register(
        self, estimator: Any, reference: _Keyframe, cloud: np.ndarray, init: np.ndarray | None, viewpoint
    ) -> Any:
        """One ``estimator.estimate`` of the reference scan to ``cloud`` (network calls counted)."""
        extra = {}
        accepts = inspect.signature(estimator.estimate).parameters
        if init is not None:
            init = exp_map(log_map(init))  # re-orthonormalised: products of rotations drift
            if "init_translation" in accepts:
                # With partial views the clouds' centroids are no guess of the translation; the
                # predicted rotation about the centre estimate is.
                extra["init_translation"] = (np.eye(3) - init) @ self.center
        wants_information = self.rotation_information_weighting or (
            self.center_information and self.known_center is None
        )
        if wants_information and "information" in accepts:
            extra["information"] = True  # only the centre estimate uses it
        result = estimator.estimate(reference.cloud, cloud, init=init, viewpoint=viewpoint, **extra)
        self.network_calls += int(getattr(result, "network_calls", 0))
        self.registrations += 1
        return result

    def _estimate_uncertainty(self, result: Any, std: float) -> dict[str, Any]:
        """The orientation filter's uncertainty of an estimate of standard deviation ``std`` (rad):
        ``{"rotation_std": std}``, or with ``rotation_information_weighting`` and a result that carries
        ``rotation_information``, ``{"rotation_covariance": C}`` with the same mean precision (``1 /
        std^2`` averaged over the directions) spread by the information's shape: ``C = std^2 V diag(mean(l)
        / l) V^T`` for the information's eigenvalues ``l`` (floored at ``min_information_share`` of their
        mean) and eigenvectors ``V``."""
        information = getattr(result, "rotation_information", None)
        if not self.rotation_information_weighting or information is None:
            return {"rotation_std": std}
        information = np.asarray(information, dtype=np.float64)
        if information.shape != (3, 3) or not np.all(np.isfinite(information)):
            return {"rotation_std": std}
        values, vectors = np.linalg.eigh((information + information.T) / 2.0)
        mean = float(np.mean(values))
        if not mean > 0:
            return {"rotation_std": std}
        shares = np.maximum(values / mean, self.min_information_share)
        return {"rotation_covariance": std**2 * (vectors / shares) @ vectors.T}

    def _count_source(self, source: str) -> None:
        """Count the estimate the tracker used by where it came from."""
        if source == "icp":
            self.icp_estimates += 1
        elif source == "network":
            self.network_estimates += 1
        else:
            self.other_estimates += 1

    def _add_keyframe(
        self, cloud: np.ndarray, orientation: np.ndarray, chain_orientation: np.ndarray | None = None
    ) -> None:
        self._keyframe_sequence += 1
        key = _Keyframe(cloud, orientation, sequence=self._keyframe_sequence, time=self._time)
        if chain_orientation is not None:
            key.chain_orientation = chain_orientation.copy()
        self._keyframes.append(key)
        self.keyframes_added += 1
        if len(self._keyframes) > self.max_keyframes:
            # Drop the least used keyframe after the first (the reset's, which anchors everything).
            drop = 1 + min(range(len(self._keyframes) - 2), key=lambda i: self._keyframes[1 + i].uses)
            del self._keyframes[drop]
        self._last_keyframe = len(self._keyframes) - 1

    def _agrees_with_spin_model(self, reference: _Keyframe, orientation: np.ndarray) -> bool:
        """Whether ``orientation`` is within ``keyframe_model_deg`` of the reference keyframe's orientation
        carried to now on the spin filter's motion (checked when the reference is less than
        ``keyframe_model_span_deg`` of turn back)."""
        if self.keyframe_model_deg is None:
            return True
        elapsed = self._time - reference.time
        if self.predictor.spin_rate * elapsed > self.keyframe_model_span:
            return True
        model = self.predictor.spin_filter.rotation_over(elapsed) @ reference.orientation
        if np.degrees(_angle(model, orientation)) <= self.keyframe_model_deg:
            return True
        self.keyframes_refused += 1
        return False

    def _coast(self, reason: str) -> TrackerStep:
        self.predictor.coast()
        return self._step("coasted", reason, "", float("nan"), 0, -1)

    def _step(
        self, status: StepStatus, reason: str, source: str, fitness: float, calls: int, keyframe: int
    ) -> TrackerStep:
        return TrackerStep(status, reason, source, fitness, calls, self.predicted_targets(), keyframe)


__all__ = ["GroundTruthEstimator", "RegistrationEstimate", "TargetTracker", "TrackerStep"]
