"""A non-editable install works from another directory and installs no top-level ``envs``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHECK = """
import importlib.util, gymnasium as gym, sb3_cher
assert sb3_cher.__file__.startswith({target!r}), sb3_cher.__file__
assert importlib.util.find_spec("envs") is None, "a top-level 'envs' module is installed"
env = gym.make("SpaceRobotDualArm-v0")
obs, _ = env.reset(seed=0)
assert obs["observation"].shape == (43,)
assert "cher-p" in sb3_cher.list_pretrained()
print("ok")
"""


def test_wheel_installs_and_runs_elsewhere(tmp_path):
    wheel_dir, target = tmp_path / "wheel", tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", str(wheel_dir), str(REPO)], check=True, cwd=tmp_path)
    (wheel,) = wheel_dir.glob("sb3_cher-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)], check=True)
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run(
        [sys.executable, "-c", CHECK.format(target=str(target))],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
