"""One run, in its own process: ``python -m sb3_cher.experiments.worker RUN_DIR``.

Reads ``RUN_DIR/spec.json`` (:class:`~sb3_cher.experiments.runner.RunSpec`), trains with
``sb3-cher train`` (rl_zoo3) from the config it writes to ``RUN_DIR/config.yml``, tests the final model
on the spec's episodes (``test.json``) and writes ``DONE.json`` last. Any error exits non-zero, and the
driver reports the run as failed with this process's log.
"""

from __future__ import annotations

import datetime
import json
import os
import pickle
import platform
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

import sb3_cher  # noqa: F401  (registers the envs)
from sb3_cher.experiments.callbacks import NormalizedPredictor
from sb3_cher.experiments.runner import RunSpec

CURVE_CALLBACK = "sb3_cher.experiments.callbacks.TestCurveCallback"


def write_run_config(spec: RunSpec, run_dir: Path) -> Path:
    """Write the rl-zoo config of the run: the committed entry, the budget and the test-curve callback."""
    hyperparams = dict(spec.hyperparams)
    hyperparams["n_timesteps"] = spec.n_timesteps
    curve = {
        CURVE_CALLBACK: {
            "path": str(run_dir / "test_curve.csv"),
            "env_id": spec.test_env,
            "eval_freq": spec.curve_freq,
            "n_episodes": spec.curve_episodes,
            "seed": spec.test_seed,
        }
    }
    existing = hyperparams.get("callback")
    callbacks = [] if existing is None else existing if isinstance(existing, list) else [existing]
    hyperparams["callback"] = [*callbacks, curve]
    path = run_dir / "config.yml"
    with open(path, "w") as f:
        f.write(f"# written by sb3_cher.experiments from {spec.config_file} [{spec.env_id}]\n")
        yaml.safe_dump({spec.env_id: hyperparams}, f, sort_keys=False)
    return path


def trained_model_path(run_dir: Path, spec: RunSpec) -> Path:
    """The final model rl_zoo3 saved (``train/<algo>/<env>_<n>/<env>.zip``, the newest run folder)."""
    candidates = sorted((run_dir / "train" / spec.algo).glob(f"{spec.env_id}_*/{spec.env_id}.zip"))
    if not candidates:
        raise FileNotFoundError(f"no trained model {spec.env_id}.zip under {run_dir / 'train' / spec.algo}")
    return max(candidates, key=lambda p: p.stat().st_mtime)


def load_run_policy(run_dir: str | Path, env: gym.Env | None = None) -> NormalizedPredictor:
    """Load a finished run's final model (with its observation normaliser, if it trained with one).

    :param run_dir: a run folder (see :mod:`sb3_cher.experiments.runner`).
    :param env: env to attach (HER models need one); default the run's test env.
    """
    from sb3_cher.zoo import algorithm_class

    run_dir = Path(run_dir)
    spec = RunSpec.from_json((run_dir / "spec.json").read_text())
    model_path = trained_model_path(run_dir, spec)
    model = algorithm_class(spec.algo).load(str(model_path), env=env or gym.make(spec.test_env), device="cpu")
    normalizer_path = model_path.parent / spec.env_id / "vecnormalize.pkl"
    vec_normalize = None
    if normalizer_path.is_file():
        with open(normalizer_path, "rb") as f:
            vec_normalize = pickle.load(f)
        vec_normalize.training = False  # test episodes must not move the statistics
    return NormalizedPredictor(model, vec_normalize)


def machine_description() -> dict[str, Any]:
    return {
        "host": platform.node(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m sb3_cher.experiments.worker RUN_DIR", file=sys.stderr)
        return 2
    from sb3_cher.cli import train_main
    from sb3_cher.evaluation import evaluate

    run_dir = Path(argv[0]).resolve()
    spec = RunSpec.from_json((run_dir / "spec.json").read_text())
    config = write_run_config(spec, run_dir)
    train_args = [
        "--algo", spec.algo, "--env", spec.env_id, "--conf-file", str(config), "--seed", str(spec.seed),
        "-f", str(run_dir / "train"), "-n", str(spec.n_timesteps), "--num-threads", "1", "--eval-freq", "-1",
    ]  # fmt: skip
    print(f"[worker] sb3-cher train {' '.join(train_args)}", flush=True)
    start = time.time()
    status = train_main(train_args)
    train_wall = time.time() - start
    if status != 0:
        return status
    start = time.time()
    policy = load_run_policy(run_dir)
    summary = evaluate(
        policy, spec.test_env, n_episodes=spec.test_episodes, seed=spec.test_seed, progress=False
    )
    summary.write_json(str(run_dir / "test.json"))
    print(summary.table(), flush=True)
    record = {
        "label": spec.label,
        "key": spec.key,
        "seed": spec.seed,
        "n_timesteps": spec.n_timesteps,
        "model": str(trained_model_path(run_dir, spec).relative_to(run_dir)),
        "stats": summary.stats(),
        "train_wall_s": train_wall,
        "test_wall_s": time.time() - start,
        "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_description(),
    }
    tmp = run_dir / "DONE.json.tmp"
    tmp.write_text(json.dumps(record, indent=2))
    os.replace(tmp, run_dir / "DONE.json")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
