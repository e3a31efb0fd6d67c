"""Per-step diagnostics of one tracking episode: keyframe used, fitness, deviation, error split about the spin axis."""
import sys, json
import numpy as np, torch
from tqdm import tqdm
import envs.tracking_env as te
from sb3_cher.experiments.tracking import EXPERIMENT_LIDAR, _run_cells
from sb3_cher.tracking.runner import episode_metrics
from sb3_cher.tracking import tracker as trk
from sb3_cher.common.so3 import log_map

seed, rate = int(sys.argv[1]), float(sys.argv[2])  # usage: step_diagnostics.py SEED RATE [TRACKER_JSON [FIRST LAST]]
kw = json.loads(sys.argv[3]) if len(sys.argv) > 3 else None
window = (int(sys.argv[4]), int(sys.argv[5])) if len(sys.argv) > 5 else (0, 60)
torch.set_num_threads(1)
ENV = {}
orig_step = te.TrackingEnv._make_tracker if hasattr(te, "TrackingEnv") else None
rows = []
orig_update = trk.TargetTracker.update
orig_register = trk.TargetTracker._register
def register(self, estimator, reference, cloud, init, viewpoint):
    r = orig_register(self, estimator, reference, cloud, init, viewpoint)
    self._diag_last = (reference, r)
    return r
def update(self, scan, t, viewpoint=None, observed_points=None):
    env = ENV["env"]
    nk = len(self._keyframes)
    self._diag_last = None
    step = orig_update(self, scan, t, viewpoint, observed_points)
    truth = env.object.relative_rotation(0.0, t)
    axis = env.object.axis * np.sign(env.object.spin_rate or 1.0)
    err = log_map(self.predictor.orientation @ truth.T)
    along = float(np.degrees(err @ axis)); off = float(np.degrees(np.linalg.norm(err - (err @ axis) * axis)))
    info = ""
    if self._diag_last is not None:
        ref, r = self._diag_last
        kidx = next((i for i, k in enumerate(self._keyframes) if k is ref), -1)
        # error of the reference keyframe vs truth at its time
        kt = env.object.relative_rotation(0.0, ref.time)
        kerr = np.degrees(np.linalg.norm(log_map(ref.orientation @ kt.T)))
        RI = getattr(r, "rotation_information", None)
        ax_info = float(axis @ RI @ axis) if RI is not None else float("nan")
        ev = np.linalg.eigvalsh(RI) if RI is not None else [np.nan]*3
        # estimate error (registration times ref orientation vs truth)
        est = np.asarray(r.rotation) @ ref.orientation
        eerr = log_map(est @ truth.T)
        info = (f"key {kidx} (t={ref.time:.2f}, err {kerr:.2f}) fit {getattr(r,'fitness',np.nan):.2f} "
                f"est err along {np.degrees(eerr@axis):+.2f} off {np.degrees(np.linalg.norm(eerr-(eerr@axis)*axis)):.2f} "
                f"I_axis {ax_info:.0f} eig {ev[0]:.0f}/{ev[1]:.0f}/{ev[2]:.0f}")
    cen = np.linalg.norm(self.center - env.object.center); info = f"centre off {cen:.3f} m n_t {self._center_estimator.num_transforms} " + info
    rows.append((round(t / self.dt), step.status, along, off, len(self._keyframes) > nk, info))
    return step
trk.TargetTracker.update = update
trk.TargetTracker._register = register
orig_make = te.make_tracking_env if hasattr(te, "make_tracking_env") else None
import sb3_cher.experiments.tracking as ex
mk = ex.make_tracking_env
def make(*a, **k):
    env = mk(*a, **k); ENV["env"] = env.unwrapped if hasattr(env, "unwrapped") else env; return env
ex.make_tracking_env = make
env_kwargs = {"scan": "lidar", "lidar_config": dict(EXPERIMENT_LIDAR)}
if kw: env_kwargs["tracker_kwargs"] = kw
traces = _run_cells("cher", (0.45, 1), "estimator", [rate], [seed], 200, tqdm(disable=True), env_kwargs)
tr = traces[rate][0]
m = episode_metrics(tr)
print(f"mean after {m['mean_after']:.4f} m {tr.counters}")
for s, st, al, of, newk, info in rows:
    if window[0] <= s < window[1]:
        print(f"{s:3d} {st:9s} err along {al:+6.2f} off {of:5.2f} {'NEWKEY' if newk else '      '} {info}")
