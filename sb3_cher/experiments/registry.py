"""The algorithms of the paper's Table 1 and the tasks they are compared on.

Every learned algorithm is a zoo algorithm name plus a committed rl-zoo config file in
``zoo_configs/`` (installed as ``sb3_cher.zoo_configs``; one entry per env ID); dense-reward
baselines train on the task's dense env and every algorithm is tested on the same episodes of the
task's sparse env, which reports the final
per-arm errors ``e1``, ``e2`` and the per-step cost ``c_t`` (Eq. 8) in its infos whatever the reward.
Model-based rows (controllers from :data:`sb3_cher.controllers.CONTROLLERS`) need no training.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sb3_cher.zoo_configs import CONFIG_DIR

#: Table 1 of the paper: (e1 mean, e1 std, e2 mean, e2 std, cost mean, cost std), by row label.
PAPER_TABLE1: dict[str, tuple[float, float, float, float, float, float]] = {
    "Wu's method": (0.324, 0.012, 0.323, 0.010, 9.765, 0.839),
    "Wang's method": (0.255, 0.110, 0.171, 0.085, 8.196, 0.384),
    "SAC-D": (0.096, 0.077, 0.100, 0.031, 5844.0, 1846.0),
    "HER-R+C": (0.331, 0.052, 0.371, 0.035, 40.462, 8.620),
    "CHER-L": (0.013, 0.002, 0.014, 0.002, 139.207, 12.170),
    "CHER-P (λp=0)": (0.012, 0.002, 0.014, 0.002, 135.440, 11.918),
    "CHER-P (λp=1)": (0.012, 0.002, 0.014, 0.003, 134.865, 11.404),
    "CHER-P (λp=0.5)": (0.014, 0.002, 0.015, 0.004, 131.838, 10.558),
}


@dataclass(frozen=True)
class Task:
    """A reaching task: the sparse env every algorithm is tested on and its dense-reward twin.

    :param eval_env: env ID of the test episodes (sparse reward, ``info`` with ``e1``/``e2``/``cost``).
    :param dense_env: env ID the dense-reward baselines train on (its config entry may set
        ``env_kwargs`` such as ``reward_type: dense`` when the dense version has no ID of its own).
    :param two_arms: the env reports two per-arm errors (``e2`` is meaningful).
    """

    eval_env: str
    dense_env: str
    two_arms: bool


TASKS: dict[str, Task] = {
    "SpaceRobotDualArm-v0": Task("SpaceRobotDualArm-v0", "SpaceRobotDualArmDense-v0", two_arms=True),
    # the fast 2-D goal env (tests and --quick demonstrations of the machinery)
    "ConstrainedPointGoal-v0": Task("ConstrainedPointGoal-v0", "ConstrainedPointGoal-v0", two_arms=False),
}


@dataclass(frozen=True)
class Algorithm:
    """A learned row of Table 1.

    :param label: the row label (the paper's name).
    :param key: short file-system-safe name (run folders, ``--algorithms``).
    :param algo: zoo algorithm name (``"cher"``, ``"ddpg"``, ``"ppo"``, ``"sac"``).
    :param config: config file name in :data:`CONFIG_DIR`.
    :param dense: trains on the task's dense env.
    :param group: ``"baseline"`` (Fig. 3-A) or ``"constrained"`` (Fig. 3-B).
    """

    label: str
    key: str
    algo: str
    config: str
    dense: bool
    group: str

    def config_path(self, config_dir: str | Path | None = None) -> Path:
        return Path(config_dir or CONFIG_DIR) / self.config

    def train_env(self, task: Task) -> str:
        return task.dense_env if self.dense else task.eval_env


@dataclass(frozen=True)
class ModelBased:
    """A model-based row: a controller of :data:`sb3_cher.controllers.CONTROLLERS` (no training)."""

    label: str
    key: str
    controller: str


ALGORITHMS: tuple[Algorithm, ...] = (
    Algorithm("Wu's method", "wu_ddpg", "ddpg", "wu_ddpg_dense.yml", dense=True, group="baseline"),
    Algorithm("Wang's method", "wang_ppo", "ppo", "wang_ppo_dense.yml", dense=True, group="baseline"),
    Algorithm("SAC-D", "sac_d", "sac", "sac_dense.yml", dense=True, group="baseline"),
    Algorithm("HER-R+C", "her_rc", "cher", "her_rc.yml", dense=False, group="constrained"),
    Algorithm("CHER-L", "cher_l", "cher", "cher_l.yml", dense=False, group="constrained"),
    Algorithm("CHER-P (λp=0)", "cher_p0", "cher", "cher_p0.yml", dense=False, group="constrained"),
    Algorithm("CHER-P (λp=1)", "cher_p1", "cher", "cher_p1.yml", dense=False, group="constrained"),
    Algorithm("CHER-P (λp=0.5)", "cher_p05", "cher", "cher.yml", dense=False, group="constrained"),
)

#: CHER-P at the other penalties of the lambda_p sweep (a cost-accuracy front beside Table 1, in
#: ``docs/results/space_robot/penalty_sweep.md``): not in the paper's table, so not in Table 1's default
#: rows; run with ``sb3-cher experiment table1 --algorithms cher_p025 cher_p2 cher_p4``.
SWEEP_ALGORITHMS: tuple[Algorithm, ...] = (
    Algorithm("CHER-P (λp=0.25)", "cher_p025", "cher", "cher_p025.yml", dense=False, group="constrained"),
    Algorithm("CHER-P (λp=2)", "cher_p2", "cher", "cher_p2.yml", dense=False, group="constrained"),
    Algorithm("CHER-P (λp=4)", "cher_p4", "cher", "cher_p4.yml", dense=False, group="constrained"),
)

#: The CHER-P rows of Table 1 and of the sweep, by algorithm key: their penalty coefficient lambda_p.
PENALTY_SWEEP: dict[str, float] = {
    "cher_p0": 0.0,
    "cher_p025": 0.25,
    "cher_p05": 0.5,
    "cher_p1": 1.0,
    "cher_p2": 2.0,
    "cher_p4": 4.0,
}

MODEL_BASED: tuple[ModelBased, ...] = (
    ModelBased("Jacobian controller (model-based)", "jacobian", controller="jacobian"),
)

#: The variant the paper ships and Fig. 3-A compares with the baselines.
REFERENCE_KEY = "cher_p05"


def get_task(env_id: str) -> Task:
    """Return the task of ``env_id``.

    :raises ValueError: naming the known tasks.
    """
    if env_id not in TASKS:
        raise ValueError(f"no experiment task for env {env_id!r}; known tasks: {sorted(TASKS)}")
    return TASKS[env_id]


def select_algorithms(keys: list[str] | None) -> list[Algorithm]:
    """Return the algorithms named by ``keys``, Table 1's then the sweep's, each in registry order;
    Table 1's rows (:data:`ALGORITHMS`) for ``None``.

    :raises ValueError: naming an unknown key and the valid ones.
    """
    known = ALGORITHMS + SWEEP_ALGORITHMS
    by_key = {a.key: a for a in known}
    if not keys:
        return list(ALGORITHMS)
    unknown = [k for k in keys if k not in by_key]
    if unknown:
        raise ValueError(f"unknown algorithm key(s) {unknown}; valid keys: {list(by_key)}")
    return [a for a in known if a.key in keys]
