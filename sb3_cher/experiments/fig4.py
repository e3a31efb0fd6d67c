"""``sb3-cher experiment fig4``: robustness of a trained policy (the paper's Fig. 3-C and Fig. 4).

a) Errors e1, e2 during an episode for ``--pairs`` random start/target pairs (random start
   configurations: the paper's policy trained from the nominal start only; a policy trained with
   random starts, such as the shipped ``cher-p``'s second stage, has seen such starts), each
   repeated ``--repetitions`` times. The env and the policy are deterministic, so the repetitions
   differ by Gaussian noise of std ``--action-noise`` added to every normalised joint
   speed command (actuator noise; with 0 all repetitions are the same episode).
b) Errors e1, e2 during an episode with the base mass at ``--masses`` fractions of its nominal
   400 kg (the policy trained at 400 kg), on the same ``--mass-episodes`` test episodes each.

Writes ``fig4.png``, ``fig4.md`` (final errors per pair and per mass) and ``fig4.json`` (the mean
error at every step).
"""

from __future__ import annotations

import argparse
import inspect
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_cher.common.figures import pyplot, save_figure
from sb3_cher.envs.tasks.dual_arm_reach import SUCCESS_DISTANCE
from sb3_cher.experiments.common import experiment_parser, output_dir, page_header

ENV_ID = "SpaceRobotDualArm-v0"


def nominal_base_mass() -> float:
    """The env's default base mass (kg)."""
    from sb3_cher.envs.space_robot_env import SpaceRobotDualArmEnv

    return float(inspect.signature(SpaceRobotDualArmEnv.__init__).parameters["base_mass"].default)


def error_trajectory(
    policy: Any, env: gym.Env, seed: int, noise_std: float = 0.0, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Run one episode; return the (steps + 1, 2) errors e1, e2 from the reset to the last step.

    :param noise_std: std of Gaussian noise added to each normalised action (then clipped to [-1, 1]).
    :param rng: generator of the noise (required when ``noise_std > 0``).
    """
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    from sb3_cher.evaluation import rollout

    if noise_std > 0 and rng is None:
        raise ValueError("error_trajectory needs rng when noise_std > 0")
    task = env.unwrapped.task
    errors: list[Any] = []

    def noisy(action: np.ndarray) -> np.ndarray:
        assert rng is not None
        return np.clip(action + rng.normal(0.0, noise_std, size=np.shape(action)), -1.0, 1.0)

    def first(obs: Any, _info: dict) -> None:
        errors.append(task.arm_distances(obs["achieved_goal"], obs["desired_goal"]))

    perturb = noisy if noise_std > 0 else None
    for step in rollout(policy, env, seed, perturb=perturb, on_reset=first):
        errors.append((step.info["e1"], step.info["e2"]))
    return np.asarray(errors, dtype=float)


def resolve_policy(model: str, algo: str, log_dir: str) -> tuple[Any, str]:
    """Return ``(policy, description)`` for ``--model``.

    ``auto``: the shipped ``cher-p`` if the package has it, else the newest finished CHER-P (λp=0.5)
    run under ``log_dir``. A run folder, a model file, a shipped name or a controller name also work.
    """
    from sb3_cher.cli import load_policy
    from sb3_cher.experiments.worker import load_run_policy
    from sb3_cher.pretrained import list_pretrained

    if model == "auto":
        if "cher-p" in list_pretrained():
            model = "cher-p"
        else:
            done = sorted(Path(log_dir).glob("cher_p05/*/seed_*/DONE.json"), key=lambda p: p.stat().st_mtime)
            if not done:
                raise ValueError(
                    "--model auto: no shipped 'cher-p' policy and no finished CHER-P run under "
                    f"{log_dir}; pass --model (a model file, run folder, shipped name or controller)"
                )
            model = str(done[-1].parent)
    if Path(model).is_dir():
        if not (Path(model) / "DONE.json").is_file():
            raise ValueError(f"run folder {model} has no DONE.json (the run did not finish)")
        return load_run_policy(model, gym.make(ENV_ID)), f"run folder `{model}`"
    description = f"`{model}`"
    if model in list_pretrained():
        description += f" (shipped: {list_pretrained()[model]})"
    return load_policy(model, algo, ENV_ID, {}), description


def summarise(trajectories: np.ndarray) -> dict[str, Any]:
    """Statistics of (n, steps + 1, 2) error trajectories: final errors and per-step mean/percentiles."""
    final = trajectories[:, -1, :]
    return {
        "n": int(len(trajectories)),
        "initial_e1": float(trajectories[:, 0, 0].mean()),
        "initial_e2": float(trajectories[:, 0, 1].mean()),
        "final_e1_mean": float(final[:, 0].mean()),
        "final_e1_std": float(final[:, 0].std()),
        "final_e2_mean": float(final[:, 1].mean()),
        "final_e2_std": float(final[:, 1].std()),
        "success_rate": float(np.mean(np.all(final <= SUCCESS_DISTANCE, axis=1))),
        "mean": trajectories.mean(axis=0).tolist(),
        "p05": np.percentile(trajectories, 5, axis=0).tolist(),
        "p95": np.percentile(trajectories, 95, axis=0).tolist(),
    }


def plot(
    pairs: list[dict[str, Any]], masses: list[dict[str, Any]], dt: float, path: Path, title: str
) -> None:
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for i, pair in enumerate(pairs):
        mean, low, high = (np.asarray(pair[k]) for k in ("mean", "p05", "p95"))
        t = np.arange(len(mean)) * dt
        for arm, style in ((0, "-"), (1, "--")):
            colour = f"C{i}"
            axes[0].plot(t, mean[:, arm], style, color=colour, label=f"pair {i + 1} e{arm + 1}")
            axes[0].fill_between(t, low[:, arm], high[:, arm], color=colour, alpha=0.15)
    axes[0].set_title(
        f"a) {len(pairs)} random start/target pairs, {pairs[0]['n']} repetitions each (5-95 %)", fontsize=9
    )
    for i, entry in enumerate(masses):
        mean = np.asarray(entry["mean"])
        t = np.arange(len(mean)) * dt
        for arm, style in ((0, "-"), (1, "--")):
            axes[1].plot(t, mean[:, arm], style, color=f"C{i}", label=f"{entry['mass_kg']:.0f} kg e{arm + 1}")
    axes[1].set_title(
        f"b) base mass {masses[0]['mass_kg']:.0f}-{masses[-1]['mass_kg']:.0f} kg, "
        f"mean of {masses[0]['n']} episodes",
        fontsize=9,
    )
    for ax in axes:
        ax.axhline(SUCCESS_DISTANCE, color="gray", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("time in the episode (s)")
        ax.set_ylabel("distance to target (m)")
        ax.legend(fontsize=6, ncol=2)
    save_figure(fig, path, title)


def metres(mean: float, std: float | None = None) -> str:
    """``mean ± std`` (or ``mean``) in m, with enough digits for sub-millimetre errors."""
    small = max(abs(mean), abs(std or 0.0)) < 1e-3
    text = f"{mean:.1e}" if small else f"{mean:.4f}"
    if std is not None:
        text += f" ± {std:.1e}" if small else f" ± {std:.4f}"
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = experiment_parser("fig4", __doc__)
    parser.add_argument(
        "--model", default="auto", help="auto | run folder | model .zip | shipped name | controller"
    )
    parser.add_argument("--algo", default="cher", help="zoo algorithm of a model file")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--repetitions", type=int, default=None, help="repetitions per pair (default 100)")
    parser.add_argument(
        "--action-noise", type=float, default=0.1, help="std of the noise on normalised actions"
    )
    parser.add_argument(
        "--masses",
        type=float,
        nargs="*",
        default=None,
        help="base mass fractions of nominal (default 0.5 0.6 ... 1.0)",
    )
    parser.add_argument("--mass-episodes", type=int, default=None, help="test episodes per mass (default 20)")
    parser.add_argument("--seed", type=int, default=20_000, help="seed of the first pair / mass test episode")
    parser.add_argument("--quick", action="store_true", help="10 repetitions, 5 episodes per mass, 3 masses")
    parser.add_argument("--log-dir", default="logs/experiments", help="where --model auto looks for runs")
    parser.add_argument("--output", default=None, help="output folder (default: docs/results)")
    parser.add_argument(
        "--note",
        action="append",
        default=[],
        help="a line printed under the policy on the page (e.g. how a model file was trained: its "
        "command, steps, start states); repeatable",
    )
    parser.add_argument("--no-progress", action="store_true")
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    repetitions = args.repetitions or (10 if args.quick else 100)
    mass_episodes = args.mass_episodes or (5 if args.quick else 20)
    fractions = args.masses or ([0.5, 0.75, 1.0] if args.quick else [0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    if args.pairs < 1 or repetitions < 1 or mass_episodes < 1:
        raise ValueError("--pairs, --repetitions and --mass-episodes must be >= 1")
    if any(not 0 < f <= 2 for f in fractions):
        raise ValueError(f"--masses must be fractions in (0, 2], got {fractions}")
    if args.action_noise < 0:
        raise ValueError(f"--action-noise must be >= 0, got {args.action_noise}")
    if any(not note.strip() for note in args.note):
        raise ValueError("--note must not be empty")
    # one small forward pass per step: a second torch thread only adds contention (measured: an
    # episode took 4.9 s with 2 threads and 0.39 s with 1 on the shared 2-core machine)
    import torch

    torch.set_num_threads(1)
    policy, description = resolve_policy(args.model, args.algo, args.log_dir)
    out = output_dir(args)
    nominal = nominal_base_mass()

    pairs = []
    env = gym.make(ENV_ID, random_start=True)
    dt = float(env.unwrapped.dt)
    bar = tqdm(total=args.pairs * repetitions, desc="fig4 a) pairs", disable=args.no_progress)
    for p in range(args.pairs):
        runs = []
        for r in range(repetitions):
            rng = np.random.default_rng([args.seed, p, r])
            runs.append(error_trajectory(policy, env, args.seed + p, args.action_noise, rng))
            bar.update(1)
        # the same pair without noise: what the policy does on its own, next to its robustness
        clean = error_trajectory(policy, env, args.seed + p)[-1]
        pairs.append(
            {
                "seed": args.seed + p,
                "noise_free_e1": float(clean[0]),
                "noise_free_e2": float(clean[1]),
                **summarise(np.stack(runs)),
            }
        )
    bar.close()
    env.close()

    masses = []
    bar = tqdm(total=len(fractions) * mass_episodes, desc="fig4 b) masses", disable=args.no_progress)
    for fraction in sorted(fractions):
        env = gym.make(ENV_ID, base_mass=fraction * nominal)
        runs = []
        for i in range(mass_episodes):
            runs.append(error_trajectory(policy, env, args.seed + i))
            bar.update(1)
        env.close()
        masses.append({"fraction": fraction, "mass_kg": fraction * nominal, **summarise(np.stack(runs))})
    bar.close()

    # A model file says nothing of its training (a shipped policy has its record): the notes do.
    details: dict[str, Any] = {"Policy": description}
    details |= {f"Note {i + 1}" if len(args.note) > 1 else "Note": n for i, n in enumerate(args.note)}
    details |= {
        "a)": f"{args.pairs} pairs (random_start=True, seeds {args.seed}..{args.seed + args.pairs - 1}), "
        f"{repetitions} repetitions each with action noise std {args.action_noise}",
        "b)": f"base mass fractions {', '.join(f'{f:g}' for f in sorted(fractions))} of {nominal:g} kg, "
        f"{mass_episodes} "
        f"episodes each (seeds {args.seed}..{args.seed + mass_episodes - 1}, nominal start, no noise)",
    }
    title = f"Fig. 4 on {ENV_ID}: robustness of the trained policy"
    # the notes are printed under the policy; the command line only says there were some
    shown = [
        a
        for i, a in enumerate(argv)
        if a != "--note" and not a.startswith("--note=") and (i == 0 or argv[i - 1] != "--note")
    ]
    shown += ["--note", "..."] * len(args.note)
    lines = page_header(title, "fig4.png", "Fig. 4", "fig4", shown, details)
    lines += [
        "",
        "## a) Random start/target pairs",
        "",
        f"Final errors with action noise (mean ± std over the {repetitions} repetitions) and, for reference, "
        "of the same pair without noise.",
        "",
        "| pair (seed) | initial e1, e2 (m) | final e1 (m) | final e2 (m) | success "
        "| noise-free final e1, e2 (m) |",
        "|---|---|---|---|---|---|",
    ]
    for p in pairs:
        lines.append(
            f"| {p['seed']} | {p['initial_e1']:.3f}, {p['initial_e2']:.3f} | "
            f"{metres(p['final_e1_mean'], p['final_e1_std'])} | "
            f"{metres(p['final_e2_mean'], p['final_e2_std'])} | "
            f"{100 * p['success_rate']:.0f} % | {metres(p['noise_free_e1'])}, {metres(p['noise_free_e2'])} |"
        )
    lines += [
        "",
        "## b) Base mass",
        "",
        "| base mass (kg) | final e1 (m) | final e2 (m) | success |",
        "|---|---|---|---|",
    ]
    for m in masses:
        lines.append(
            f"| {m['mass_kg']:.0f} ({100 * m['fraction']:.0f} %) | "
            f"{metres(m['final_e1_mean'], m['final_e1_std'])} | "
            f"{metres(m['final_e2_mean'], m['final_e2_std'])} | "
            f"{100 * m['success_rate']:.0f} % |"
        )
    lines += [
        "",
        f"Plot: `fig4.png`; per-step mean and 5/95 % errors: `fig4.json`. Success: both arms within "
        f"{SUCCESS_DISTANCE} m at the end of the episode.",
    ]
    (out / "fig4.md").write_text("\n".join(lines) + "\n")
    (out / "fig4.json").write_text(
        json.dumps({"provenance": details, "dt": dt, "pairs": pairs, "masses": masses})
    )
    plot(pairs, masses, dt, out / "fig4.png", f"Fig. 4: {description.split(' (shipped')[0].strip('`')}")
    print("\n".join(lines))
    return 0
