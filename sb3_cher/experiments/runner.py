"""Independent training runs: specification, execution, caching and scale-out.

A run is one algorithm trained with one seed by the package's own pipeline (``sb3-cher train``, i.e.
rl_zoo3 with CHER registered) and then tested on fixed episodes. Each run lives in its own folder::

    LOG_DIR/<algorithm key>/<train env>-<steps>steps-<hash>/seed_<seed>/
        spec.json        what to run (algorithm, resolved hyperparameters, budget, test episodes)
        config.yml       the rl-zoo config the run trained with (the committed entry + budget + curves)
        train.log        everything the training and the test printed
        train/           rl_zoo3's run folder (model, monitor.csv, vecnormalize.pkl, ...)
        test_curve.csv   e1, e2, cost on the test episodes during training (Fig. 3)
        test.json        per-episode results of the final model on the test episodes (Table 1)
        DONE.json        written last: the run finished (its presence is what a rerun checks)
        FAILED.json      the last attempt failed (exit status, log path, log tail)

The hash covers everything but the seed (algorithm, hyperparameters, budget, test settings), so a
changed config or budget makes new runs instead of silently reusing old ones, and a finished run is
never redone. Runs execute as separate processes: by default a local pool (one torch thread per
run, ``workers`` at a time); with Ray (``pip install ray``) on the local machine or on an existing
cluster (``address``), each run is shipped as its spec and comes back as its folder, so no shared
file system is needed.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from sb3_cher.experiments.registry import Algorithm, Task

BACKENDS = ("auto", "local", "ray")


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs, self-contained (it can be shipped to another machine).

    :param key: algorithm key (:class:`~sb3_cher.experiments.registry.Algorithm`).
    :param label: Table 1 row label.
    :param algo: zoo algorithm name.
    :param env_id: env ID it trains on.
    :param hyperparams: the resolved rl-zoo entry it trains with (from the committed config).
    :param config_file: where the entry came from (recorded, not read by the worker).
    :param seed: training seed.
    :param n_timesteps: training budget in env steps.
    :param test_env: env ID of the test episodes.
    :param test_episodes: number of test episodes of the final model.
    :param test_seed: seed of the first test episode (episode ``i`` uses ``test_seed + i``).
    :param curve_freq: env steps between learning-curve evaluations.
    :param curve_episodes: test episodes per learning-curve evaluation.
    """

    key: str
    label: str
    algo: str
    env_id: str
    hyperparams: dict[str, Any]
    config_file: str
    seed: int
    n_timesteps: int
    test_env: str
    test_episodes: int
    test_seed: int
    curve_freq: int
    curve_episodes: int

    def group_hash(self) -> str:
        """Hash of everything but the seed: runs of one experiment setting share it."""
        content = {k: v for k, v in asdict(self).items() if k not in ("seed", "config_file", "label")}
        return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:8]

    def relative_dir(self) -> Path:
        return (
            Path(self.key)
            / f"{self.env_id}-{self.n_timesteps}steps-{self.group_hash()}"
            / f"seed_{self.seed}"
        )

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, default=str)

    @classmethod
    def from_json(cls, text: str) -> RunSpec:
        return cls(**json.loads(text))


def make_spec(
    algorithm: Algorithm,
    task: Task,
    seed: int,
    n_timesteps: int | None,
    test_episodes: int,
    test_seed: int,
    curve_freq: int,
    curve_episodes: int,
    config_dir: str | Path | None = None,
) -> RunSpec:
    """Build the spec of one run from the committed config of ``algorithm`` for ``task``.

    :param n_timesteps: budget; ``None`` uses the config's ``n_timesteps``.
    :raises ValueError: when the config is missing, has no entry for the env or an unknown key.
    """
    from sb3_cher.zoo import validate_zoo_config

    config_file = algorithm.config_path(config_dir)
    if not config_file.is_file():
        raise ValueError(f"config file {config_file} of {algorithm.label!r} does not exist")
    env_id = algorithm.train_env(task)
    hyperparams = validate_zoo_config(str(config_file), algorithm.algo, env_id)
    budget = int(hyperparams["n_timesteps"] if n_timesteps is None else n_timesteps)
    if budget < 1 or seed < 0 or test_episodes < 1 or curve_freq < 1 or curve_episodes < 1:
        raise ValueError(
            f"need steps >= 1, seed >= 0, test/curve episodes >= 1 and curve_freq >= 1; got steps={budget}, "
            f"seed={seed}, test_episodes={test_episodes}, curve_freq={curve_freq}, "
            f"curve_episodes={curve_episodes}"
        )
    return RunSpec(
        key=algorithm.key,
        label=algorithm.label,
        algo=algorithm.algo,
        env_id=env_id,
        hyperparams=hyperparams,
        config_file=str(config_file),
        seed=int(seed),
        n_timesteps=budget,
        test_env=task.eval_env,
        test_episodes=int(test_episodes),
        test_seed=int(test_seed),
        curve_freq=int(curve_freq),
        curve_episodes=int(curve_episodes),
    )


@dataclass
class RunOutcome:
    """What became of a run: ``status`` is ``"done"``, ``"cached"`` (finished before) or ``"failed"``."""

    spec: RunSpec
    run_dir: Path
    status: str
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status in ("done", "cached")

    @property
    def log_path(self) -> Path:
        return self.run_dir / "train.log"


def run_is_done(run_dir: Path) -> bool:
    return (run_dir / "DONE.json").is_file()


def _read_json(path: Path) -> dict[str, Any]:
    with open(path) as f:
        return json.load(f)


def _prepare(spec: RunSpec, run_dir: Path) -> None:
    """Empty the folder of an unfinished attempt (keeping its log as ``attempt-N.log``), write the spec."""
    if run_dir.exists():
        attempts = len(list(run_dir.glob("attempt-*.log")))
        if (run_dir / "train.log").is_file():
            shutil.move(str(run_dir / "train.log"), str(run_dir / f"attempt-{attempts + 1}.log"))
        for child in run_dir.iterdir():
            if child.name.startswith("attempt-"):
                continue
            shutil.rmtree(child) if child.is_dir() else child.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "spec.json").write_text(spec.to_json())


def _worker_env() -> dict[str, str]:
    env = dict(os.environ)
    # one thread per run: runs share the machine's cores between them, not inside each
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def run_worker_process(run_dir: Path, timeout: float | None = None) -> int:
    """Run :mod:`sb3_cher.experiments.worker` on a prepared folder; return its exit status."""
    with open(run_dir / "train.log", "w") as log:
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "sb3_cher.experiments.worker", str(run_dir)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=_worker_env(),
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:
            log.write(f"\n[runner] killed after the run timeout of {timeout} s\n")
            return 124
    return proc.returncode


def _record_failure(run_dir: Path, returncode: int) -> dict[str, Any]:
    log = run_dir / "train.log"
    tail = log.read_text(errors="replace").splitlines()[-20:] if log.is_file() else []
    record = {"returncode": returncode, "log": str(log), "log_tail": tail, "time": time.time()}
    (run_dir / "FAILED.json").write_text(json.dumps(record, indent=2))
    return record


def _finish(spec: RunSpec, run_dir: Path, returncode: int) -> RunOutcome:
    if returncode == 0 and run_is_done(run_dir):
        (run_dir / "FAILED.json").unlink(missing_ok=True)
        return RunOutcome(spec, run_dir, "done", _read_json(run_dir / "DONE.json"))
    return RunOutcome(spec, run_dir, "failed", _record_failure(run_dir, returncode))


def execute_local(spec: RunSpec, run_dir: Path, timeout: float | None = None) -> RunOutcome:
    """Train and test one run in a child process on this machine."""
    _prepare(spec, run_dir)
    return _finish(spec, run_dir, run_worker_process(run_dir, timeout))


def pack_folder(folder: Path, exclude: Sequence[str] = ("replay_buffer.pkl",)) -> bytes:
    """Return a gzipped tar of ``folder``'s content (replay buffers left out: they can be GBs)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and path.name not in exclude:
                tar.add(path, arcname=str(path.relative_to(folder)))
    return buffer.getvalue()


def unpack_folder(data: bytes, folder: Path) -> None:
    """Extract a :func:`pack_folder` archive into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        tar.extractall(folder, filter="data")


def execute_shipped(spec_json: str, timeout: float | None = None) -> tuple[int, bytes]:
    """Run a spec in a temporary folder of the machine this is called on; return (status, folder archive).

    This is what a Ray task executes on a cluster node.
    """
    spec = RunSpec.from_json(spec_json)
    with tempfile.TemporaryDirectory(prefix="sb3cher-run-") as tmp:
        run_dir = Path(tmp) / "run"
        _prepare(spec, run_dir)
        returncode = run_worker_process(run_dir, timeout)
        return returncode, pack_folder(run_dir)


def resolve_backend(backend: str, ray_address: str | None) -> str:
    """``"auto"`` is Ray when it is installed or an address is given, else the local pool.

    :raises ValueError: for an unknown backend, or Ray asked for but not installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid choices: {BACKENDS}")
    try:
        import ray  # noqa: F401

        has_ray = True
    except ImportError:
        has_ray = False
    if backend == "auto":
        backend = "ray" if has_ray else "local"
    if backend == "ray" and not has_ray:
        raise ValueError(
            "the ray backend (or --ray-address) needs Ray: pip install 'ray' (sb3-cher[distributed])"
        )
    if ray_address and backend != "ray":
        raise ValueError("--ray-address needs the ray backend")
    return backend


def run_all(
    specs: Sequence[RunSpec],
    log_dir: str | Path,
    workers: int = 2,
    backend: str = "local",
    ray_address: str | None = None,
    timeout: float | None = None,
    progress: bool = True,
) -> list[RunOutcome]:
    """Run every spec whose folder has no ``DONE.json``; return one outcome per spec, in order.

    :param specs: the runs.
    :param log_dir: root of the run folders.
    :param workers: runs at a time on the local pool (Ray schedules by its own resources).
    :param backend: ``"auto"``, ``"local"`` or ``"ray"`` (see :func:`resolve_backend`).
    :param ray_address: address of an existing Ray cluster (``None``: start Ray on this machine).
    :param timeout: seconds after which a run is killed and reported failed (``None``: no limit).
    :param progress: show a progress bar of finished runs.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    backend = resolve_backend(backend, ray_address)
    log_dir = Path(log_dir)
    outcomes: dict[int, RunOutcome] = {}
    pending: list[int] = []
    for i, spec in enumerate(specs):
        run_dir = log_dir / spec.relative_dir()
        if run_is_done(run_dir):
            outcomes[i] = RunOutcome(spec, run_dir, "cached", _read_json(run_dir / "DONE.json"))
        else:
            pending.append(i)
    bar = tqdm(total=len(specs), initial=len(outcomes), desc="runs", unit="run", disable=not progress)
    lock = threading.Lock()

    def report(i: int, outcome: RunOutcome) -> None:
        with lock:
            outcomes[i] = outcome
            bar.update(1)
            where = outcome.run_dir if outcome.ok else outcome.log_path
            bar.write(f"[{outcome.status}] {outcome.spec.label} seed {outcome.spec.seed}: {where}")

    if pending and backend == "local":
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = {
                pool.submit(execute_local, specs[i], log_dir / specs[i].relative_dir(), timeout): i
                for i in pending
            }
            for future in as_completed(futures):
                i = futures[future]
                try:
                    outcome = future.result()
                except Exception as err:  # e.g. the folder could not be written: report, keep going
                    run_dir = log_dir / specs[i].relative_dir()
                    run_dir.mkdir(parents=True, exist_ok=True)
                    with open(run_dir / "train.log", "a") as log:
                        log.write(f"[runner] the run could not be executed: {err!r}\n")
                    outcome = RunOutcome(specs[i], run_dir, "failed", _record_failure(run_dir, -1))
                report(i, outcome)
    elif pending:
        import ray

        if not ray.is_initialized():
            ray.init(address=ray_address) if ray_address else ray.init()
        remote = ray.remote(num_cpus=1)(execute_shipped)
        refs = {remote.remote(specs[i].to_json(), timeout): i for i in pending}
        remaining = list(refs)
        while remaining:
            ready, remaining = ray.wait(remaining, num_returns=1)
            i = refs[ready[0]]
            run_dir = log_dir / specs[i].relative_dir()
            try:
                returncode, archive = ray.get(ready[0])
            except Exception as err:  # the task itself died (node lost, ...): report it, keep going
                run_dir.mkdir(parents=True, exist_ok=True)
                (run_dir / "train.log").write_text(f"[runner] Ray task failed: {err!r}\n")
                report(i, RunOutcome(specs[i], run_dir, "failed", _record_failure(run_dir, -1)))
                continue
            if run_dir.exists():
                shutil.rmtree(run_dir)
            unpack_folder(archive, run_dir)
            report(i, _finish(specs[i], run_dir, returncode))
    bar.close()
    return [outcomes[i] for i in range(len(specs))]
