"""The wheel user's path: build the wheel outside the repository, install it into a fresh venv, and run
the documented commands from a folder that is not the repository.

The wheel is built from a copy of the checkout in a temporary folder, so no ``build/`` or
``*.egg-info`` is left in the repository. The fresh venv sees the dependencies of ``.venv`` through a
``.pth`` line (no download of torch), but not its editable install of sb3-cher: the package comes
from the wheel alone.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

CHECK = """
import importlib.metadata, importlib.util, sys, gymnasium as gym, sb3_cher
from sb3_cher.zoo_configs import CONFIG_DIR
assert sb3_cher.__file__.startswith(sys.prefix), sb3_cher.__file__
assert str(CONFIG_DIR).startswith(sys.prefix) and (CONFIG_DIR / "cher.yml").is_file(), CONFIG_DIR
assert (CONFIG_DIR / "ablations" / "shared_cost_trunk" / "cher.yml").is_file()
assert importlib.util.find_spec("envs") is None, "a top-level 'envs' module is installed"
files = [str(f) for f in importlib.metadata.files("sb3-cher")]
assert any(f.endswith("LICENSE") for f in files), "no LICENSE in the wheel"
env = gym.make("SpaceRobotDualArm-v0")
obs, _ = env.reset(seed=0)
assert obs["observation"].shape == (43,)
assert "cher-p" in sb3_cher.list_pretrained()
print("ok")
"""


#: What a copy without git leaves out (the .gitignore's build outputs and environments).
NOT_SOURCES = (".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "_build", "logs", "runs")


def _source_copy(destination: Path) -> Path:
    """The checkout's files (tracked, and untracked but not ignored) copied to ``destination``."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=REPO,
            capture_output=True,
            check=True,
        ).stdout.decode()
    except (OSError, subprocess.CalledProcessError):  # no git, or not a git checkout
        shutil.copytree(REPO, destination, ignore=shutil.ignore_patterns(*NOT_SOURCES))
        return destination
    for name in filter(None, listed.split("\0")):
        source = REPO / name
        if source.is_file():  # a tracked file deleted in the working tree is skipped
            target = destination / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    return destination


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory) -> dict[str, Path]:
    """Build the wheel from a copy of the checkout and install it (no dependencies) into a fresh venv."""
    root = tmp_path_factory.mktemp("wheel")
    before = sorted(p.name for p in REPO.iterdir())
    source = _source_copy(root / "source")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = [
        *pip,
        "wheel",
        "--no-index",
        "--no-deps",
        "--no-build-isolation",
        "-w",
        str(root / "dist"),
        str(source),
    ]
    subprocess.run(build, check=True, cwd=root)
    (wheel,) = (root / "dist").glob("sb3_cher-*.whl")
    assert sorted(p.name for p in REPO.iterdir()) == before, "the build left files in the repository"

    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    # .venv's site-packages after the venv's own: its libraries, but a plain path line does not run
    # its .pth files, so the editable install of the checkout stays invisible
    dependencies = [sysconfig.get_paths()["purelib"], *site.getsitepackages()]
    Path(purelib, "dependencies.pth").write_text("\n".join(dict.fromkeys(dependencies)) + "\n")
    subprocess.run(
        [*pip, "--python", str(python), "install", "--no-index", "--no-deps", str(wheel)], check=True
    )
    work = root / "work"  # not the repository: nothing there to import from by accident
    work.mkdir()
    return {"python": python, "cli": venv / "bin" / "sb3-cher", "work": work}


def _run(command: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"
    out = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{command}\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}"
    return out


def test_wheel_installs_trains_and_evaluates_outside_the_repository(wheel_venv):
    work, cli = wheel_venv["work"], str(wheel_venv["cli"])
    assert _run([str(wheel_venv["python"]), "-c", CHECK], work).stdout.strip().endswith("ok")
    version = _run([cli, "--version"], work).stdout.strip()
    assert version.startswith("sb3-cher ")
    # the shipped config, found inside the installed package (no --conf-file)
    train = [cli, "train", "--algo", "cher", "--env", "SpaceRobotDualArm-v0", "-n", "200", "--seed", "0"]
    train += ["--eval-freq", "-1", "--num-threads", "1", "-f", "logs"]
    printed = _run(train, work).stdout
    assert "site-packages/sb3_cher/zoo_configs/cher.yml" in printed
    model = work / "logs" / "cher" / "SpaceRobotDualArm-v0_1" / "SpaceRobotDualArm-v0.zip"
    assert model.is_file()
    evaluation = [
        cli,
        "eval",
        "--model",
        str(model),
        "--episodes",
        "2",
        "--json",
        "eval.json",
        "--no-progress",
    ]
    _run(evaluation, work)
    assert json.loads((work / "eval.json").read_text())["stats"]["episodes"] == 2
    _run([cli, "eval", "--model", "cher-p", "--episodes", "1", "--no-progress"], work)


def test_wheel_runs_the_experiment_and_the_demo_outside_the_repository(wheel_venv):
    """``experiment table1 --quick`` (one algorithm on the fast env) and ``demo --quick`` from the wheel
    (about 1.5 min on the shared 2-core CPU, in CI too: the wheel user's whole path)."""
    work, cli = wheel_venv["work"], str(wheel_venv["cli"])
    table1 = [cli, "experiment", "table1", "--quick", "--env", "ConstrainedPointGoal-v0"]
    table1 += ["--algorithms", "cher_p05", "--workers", "1", "--backend", "local", "--no-progress"]
    _run([*table1, "--output", "table1"], work)
    assert "CHER-P" in (work / "table1" / "table1.md").read_text()
    _run([cli, "demo", "--quick", "--output", "demo"], work)
    for name in ("report.md", "errors.png", "snapshots.png", "tracking.gif"):
        assert (work / "demo" / name).stat().st_size > 500, name


def test_every_package_of_the_checkout_is_in_the_wheel():
    """setup.cfg lists the packages by hand (envs/, urdf/ and zoo_configs/ are mapped into sb3_cher):
    a new sub-package left out of the list is missing from every wheel install."""
    from setuptools.config.setupcfg import read_configuration

    options = read_configuration(str(REPO / "setup.cfg"))["options"]
    listed = set(options["packages"])
    folders = {REPO / folder: package for package, folder in options["package_dir"].items()}
    found = set()
    for folder, package in folders.items():
        for init in folder.rglob("__init__.py"):
            relative = init.parent.relative_to(folder).parts
            found.add(".".join((package, *relative)))
    assert found - listed == set(), "packages missing from setup.cfg"
