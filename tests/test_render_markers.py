"""What people look at: the demo's GIF plays at the episode's speed and its pictures show the markers
their legend names (red / green true grasp points, yellow predictions)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import sb3_cher  # noqa: F401  (registers the env IDs)
from sb3_cher.cli import main as cli_main
from sb3_cher.demo import DEMO_CAMERA

#: The markers' colours as rendered (the RGB of their ``create_marker`` calls, times 255).
MARKER_COLOURS = {"red": (230, 26, 26), "green": (26, 204, 26), "yellow": (255, 217, 0)}


def colour_pixels(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 12) -> int:
    """Number of pixels within ``tolerance`` of ``rgb`` in every channel."""
    distance = np.abs(image[..., :3].astype(int) - np.asarray(rgb)).max(axis=-1)
    return int((distance <= tolerance).sum())


def test_tracking_render_shows_every_marker_in_its_colour():
    env = gym.make(
        "SpaceRobotDualArmTracking-v0", render_mode="rgb_array", render_width=240, render_height=180
    )
    try:
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape))
        sim = env.unwrapped.sim
        view = {k: v for k, v in DEMO_CAMERA.items() if k != "target"}
        # before env.render() places the markers, the robot and the satellite show none of the colours
        bare = sim.render(target=DEMO_CAMERA["target"], **view)
        for name, rgb in MARKER_COLOURS.items():
            assert colour_pixels(bare, rgb) == 0, name
        env.render()
        frame = sim.render(target=DEMO_CAMERA["target"], **view)
        for name, rgb in MARKER_COLOURS.items():
            assert colour_pixels(frame, rgb) >= 10, name
    finally:
        env.close()


def test_demo_gif_delay_and_snapshot_colours(tmp_path):
    out, gif_every = tmp_path / "demo", 2
    argv = ["demo", "--quick", "--steps", "8", "--gif-every", str(gif_every), "--snapshots", "2"]
    assert cli_main([*argv, "--output", str(out)]) == 0
    dt = gym.make("SpaceRobotDualArmTracking-v0").unwrapped.dt
    with Image.open(out / "tracking.gif") as gif:
        delays = []
        for i in range(gif.n_frames):
            gif.seek(i)
            delays.append(gif.info["duration"])
    assert len(delays) == 8 // gif_every + 1
    # one frame every gif_every steps of dt seconds: real time, in the GIF's milliseconds
    assert delays == [pytest.approx(1000 * gif_every * dt, abs=10)] * len(delays)
    snapshots = np.asarray(Image.open(out / "snapshots.png").convert("RGB"))
    for name, rgb in MARKER_COLOURS.items():
        assert colour_pixels(snapshots, rgb) >= 20, name
