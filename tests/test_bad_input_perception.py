"""Bad input to the pose estimator: weights files, settings and clouds, each refused with a message
naming the problem.

Probes that once went wrong: the shipped weights with 64 flipped bytes loaded silently and answered
31 deg off (their record holds a SHA-256: it is checked now); NaN weights loaded and failed later inside
an SVD; an empty or foreign file gave ``EOFError('')`` or torch's advice to load it with
``weights_only=False``; ``cascade_fitness=2`` and ``accept_fitness=nan`` were taken; float16 clouds were
accepted while the message said float32/64; coordinates of 1e155 overflowed to the identity.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import sb3_cher.perception.estimator as estimator_module
from sb3_cher.perception.estimator import (
    RECORD_FILE,
    PoseEstimator,
    file_sha256,
    load_weights,
    pretrained_weights_path,
    recorded_sha256,
    save_weights,
)

SHIPPED = pretrained_weights_path()
RECORD = json.loads((SHIPPED.parent / RECORD_FILE).read_text())


def _flip_bytes(data: bytes, count: int = 64, seed: int = 0) -> bytes:
    """``data`` with ``count`` bytes of the tensor storage (past the archive's header) inverted."""
    flipped = bytearray(data)
    rng = np.random.default_rng(seed)
    for index in rng.choice(np.arange(len(data) // 4, 3 * len(data) // 4), count, replace=False):
        flipped[index] ^= 0xFF
    return bytes(flipped)


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> dict[str, Path]:
    """Broken weights files, one per probe."""
    root = tmp_path_factory.mktemp("weights")
    model, names, metadata = load_weights(SHIPPED)
    files: dict[str, Path] = {}

    def broken_parameter(name: str, value: float) -> Path:
        state = {k: v.clone() for k, v in model.state_dict().items()}
        key = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
        state[key][0] = value
        copy = type(model)(model.config)
        copy.load_state_dict(state)
        save_weights(root / name, copy, names, **metadata)
        return root / name

    files["nan"] = broken_parameter("nan.pt", float("nan"))
    files["inf"] = broken_parameter("inf.pt", float("inf"))
    files["flipped"] = root / "flipped.pt"
    files["flipped"].write_bytes(_flip_bytes(SHIPPED.read_bytes()))
    files["empty"] = root / "empty.pt"
    files["empty"].write_bytes(b"")
    files["garbage"] = root / "garbage.pt"
    files["garbage"].write_bytes(b"not a torch file" * 64)
    files["foreign"] = root / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, files["foreign"])
    files["a_list"] = root / "a_list.pt"
    torch.save([1, 2, 3], files["a_list"])
    payload = torch.load(SHIPPED, weights_only=True)
    for name, change in {
        "no_config": lambda p: p.pop("model_config"),
        "no_state": lambda p: p.pop("state_dict"),
        "names_not_a_list": lambda p: p.update(class_names="bunny"),
        "other_architecture": lambda p: p["model_config"].update(encoder_channels=[8, 8, 8]),
        "not_a_tensor": lambda p: p["state_dict"].update({"encoder.extra": 1.0}),
    }.items():
        changed = {
            **payload,
            "model_config": dict(payload["model_config"]),
            "state_dict": dict(payload["state_dict"]),
        }
        change(changed)
        files[name] = root / f"{name}.pt"
        torch.save(changed, files[name])
    return files


WEIGHTS_FILES = [
    ("nan", r"weights '.*' contain NaN or inf"),
    ("inf", r"weights '.*' contain NaN or inf"),
    ("empty", r"is empty \(0 bytes\)"),
    ("garbage", r"is not a weights file written by save_weights: torch.load failed \(UnpicklingError\)"),
    ("foreign", r"is not a sb3_cher.pose_estimator/1 weights file"),
    ("a_list", r"is not a sb3_cher.pose_estimator/1 weights file"),
    ("no_config", r"lacks 'model_config' \(a dict\)"),
    ("no_state", r"lacks 'state_dict' \(a dict\)"),
    ("names_not_a_list", r"lacks 'class_names' \(a list\)"),
    ("other_architecture", r"the weights do not fit the model their config describes"),
    ("not_a_tensor", r"state_dict entry 'encoder.extra' is not a tensor"),
]


@pytest.mark.parametrize("name, message", WEIGHTS_FILES, ids=[row[0] for row in WEIGHTS_FILES])
def test_bad_weights_files_are_refused(weights, name, message):
    with pytest.raises(ValueError, match=message):
        load_weights(weights[name])
    with pytest.raises(ValueError, match=message):
        PoseEstimator.pretrained(path=weights[name])


def test_missing_weights_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"weights file .* does not exist"):
        load_weights(tmp_path / "none.pt")
    with pytest.raises(ValueError, match=r"weights file .* does not exist"):
        load_weights(tmp_path)  # a folder


def test_the_shipped_weights_match_their_record():
    assert recorded_sha256(SHIPPED) == RECORD["sha256"] == file_sha256(SHIPPED)
    initial = SHIPPED.with_name(RECORD["initial_weights"]["file"])
    assert recorded_sha256(initial) == RECORD["initial_weights"]["sha256"] == file_sha256(initial)


def test_an_explicit_digest_is_checked(weights):
    with pytest.raises(ValueError, match=rf"has SHA-256 .*, but its record says {RECORD['sha256'][:16]}"):
        load_weights(weights["flipped"], sha256=RECORD["sha256"])


@pytest.mark.parametrize("file", ["weights", "initial"])
def test_a_corrupt_shipped_file_is_refused(tmp_path, monkeypatch, file):
    """A corrupt copy in the package folder (here a stand-in folder) fails its recorded SHA-256, for the
    shipped weights and for their initial weights (``train --init-weights pretrained:...``)."""
    folder = tmp_path / "pretrained"
    folder.mkdir()
    shutil.copy(SHIPPED.parent / RECORD_FILE, folder / RECORD_FILE)
    name = RECORD["weights"] if file == "weights" else RECORD["initial_weights"]["file"]
    (folder / name).write_bytes(_flip_bytes((SHIPPED.parent / name).read_bytes()))
    monkeypatch.setattr(estimator_module, "pretrained_weights_path", lambda: folder / RECORD["weights"])
    message = r"the file is corrupt or was replaced \(reinstall sb3-cher"
    with pytest.raises(ValueError, match=message):
        load_weights(folder / name)
    if file == "weights":
        with pytest.raises(ValueError, match=message):
            PoseEstimator(method="network")  # the default model is the shipped one
        with pytest.raises(ValueError, match=message):
            PoseEstimator.pretrained()


# ------------------------------------------------------------------ PoseEstimator(...)
ESTIMATOR_ARGUMENTS = [
    ({"method": "magic"}, r"unknown method 'magic'"),
    ({"num_points": "128"}, r"num_points must be an integer >= 16, got '128'"),
    ({"num_points": 100.5}, r"num_points must be an integer >= 16"),
    ({"num_points": 8}, r"num_points must be an integer >= 16"),
    ({"max_input_points": 64}, r"max_input_points \(>= num_points = 128\) must be an integer >= 128"),
    ({"inference_threads": True}, r"inference_threads \(or None\) must be an integer >= 1"),
    ({"inference_threads": 0}, r"inference_threads \(or None\) must be an integer >= 1"),
    ({"accept_fitness": float("nan")}, r"accept_fitness must be a share of points in \[0, 1\], got nan"),
    ({"accept_fitness": "0.8"}, r"accept_fitness must be a share of points in \[0, 1\]"),
    ({"accept_fitness": 1.2}, r"accept_fitness must be a share of points in \[0, 1\]"),
    ({"switch_margin": -1}, r"switch_margin must be a share of points in \[0, 1\]"),
    ({"cascade_fitness": 2}, r"cascade_fitness must be a share of points in \[0, 1\] or None, got 2"),
    ({"cascade_fitness": float("nan")}, r"cascade_fitness must be a share of points"),
    ({"cascade_rmse": -1.0}, r"cascade_rmse must be a positive RMS residual or None"),
    ({"cascade_rmse": float("inf")}, r"cascade_rmse must be a positive RMS residual or None"),
    (
        {"method": "network", "model": "net"},
        r"model must be a RelativeRotationNet \(e.g. from load_weights\)",
    ),
]


@pytest.mark.parametrize("kwargs, message", ESTIMATOR_ARGUMENTS, ids=lambda v: repr(v)[:40])
def test_estimator_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PoseEstimator(**{"method": "symmetric_icp", **kwargs})


# ------------------------------------------------------------------ clouds
RNG = np.random.default_rng(0)
CLOUD = RNG.normal(size=(200, 3)) * np.array([1.0, 0.6, 0.3])
QUARTER_TURN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
WITH_NORMALS = np.hstack([CLOUD, np.tile([0.0, 0.0, 1.0], (200, 1))])


def _line() -> np.ndarray:
    return np.outer(np.linspace(-1, 1, 50), [1.0, 2.0, 3.0])


def _disc() -> np.ndarray:
    angles = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    return np.stack([np.cos(angles), np.sin(angles), np.zeros(200)], axis=1)


CLOUD_CALLS = [
    (
        "float16",
        lambda e: e.relative_rotation(CLOUD.astype(np.float16), CLOUD.astype(np.float16)),
        r"cloud_a must be a float32 or float64 array, got dtype float16",
    ),
    (
        "int",
        lambda e: e.relative_rotation(CLOUD.astype(int), CLOUD),
        r"cloud_a must be a float32 or float64 array, got dtype int64",
    ),
    (
        "complex",
        lambda e: e.relative_rotation(CLOUD, CLOUD + 0j),
        r"cloud_b must be a float32 or float64 array, got dtype complex128",
    ),
    (
        "strings",
        lambda e: e.relative_rotation([["a", "b", "c"]] * 20, CLOUD),
        r"cloud_a must be a float32 or float64 array",
    ),
    (
        "(N, 4)",
        lambda e: e.relative_rotation(np.zeros((50, 4)), np.zeros((50, 4))),
        r"cloud_a must have shape \(N, 3\) or \(N, 6\), got \(50, 4\)",
    ),
    ("empty", lambda e: e.relative_rotation(np.zeros((0, 3)), CLOUD), r"cloud_a is empty"),
    (
        "too few points",
        lambda e: e.relative_rotation(CLOUD[:5], CLOUD),
        r"cloud_a has 5 points; at least 16 are needed",
    ),
    (
        "NaN point",
        lambda e: e.relative_rotation(np.vstack([CLOUD, [np.nan] * 3]), CLOUD),
        r"cloud_a contains NaN or inf",
    ),
    (
        "inf point",
        lambda e: e.relative_rotation(CLOUD, np.vstack([CLOUD, [np.inf] * 3])),
        r"cloud_b contains NaN or inf",
    ),
    (
        "coordinates 1e155",
        lambda e: e.relative_rotation(CLOUD * 1e155, CLOUD @ QUARTER_TURN.T * 1e155),
        r"cloud_a has a coordinate of magnitude [0-9.]+e\+155; at most 1e\+100",
    ),
    (
        "offset 1e200",
        lambda e: e.relative_rotation(CLOUD + 1e200, CLOUD + 1e200),
        r"cloud_a has a coordinate of magnitude 1e\+200",
    ),
    (
        "normals 1e200",
        lambda e: e.relative_rotation(WITH_NORMALS * [1, 1, 1, 1, 1, 1e200], WITH_NORMALS),
        r"cloud_a has a coordinate of magnitude 1e\+200",
    ),
    (
        "zero normals",
        lambda e: e.relative_rotation(np.hstack([CLOUD, np.zeros((200, 3))]), WITH_NORMALS),
        r"cloud_a has zero-length normals",
    ),
    (
        "all points equal",
        lambda e: e.relative_rotation(np.ones((50, 3)), CLOUD),
        r"cloud_a is degenerate: all points are \(nearly\) equal",
    ),
    (
        "collinear",
        lambda e: e.relative_rotation(_line(), _line()),
        r"cloud_a is degenerate: its points are collinear",
    ),
    (
        "flat disc",
        lambda e: e.relative_rotation(_disc(), _disc()),
        r"cloud_a is degenerate: its points form a flat, round disc",
    ),
    (
        "float32 vs float64",
        lambda e: e.relative_rotation(CLOUD.astype(np.float32), CLOUD),
        r"mismatched dtypes \(float32 vs float64\)",
    ),
    (
        "3 vs 6 columns",
        lambda e: e.relative_rotation(CLOUD, WITH_NORMALS),
        r"cloud_a has 3 columns but cloud_b has 6",
    ),
    (
        "init not a rotation",
        lambda e: e.estimate(CLOUD, CLOUD, init=np.eye(3) * 2),
        r"init is not a rotation matrix",
    ),
    (
        "init NaN",
        lambda e: e.estimate(CLOUD, CLOUD, init=np.full((3, 3), np.nan)),
        r"init must be a finite \(3, 3\) rotation",
    ),
    (
        "init (2, 2)",
        lambda e: e.estimate(CLOUD, CLOUD, init=np.eye(2)),
        r"init must be a finite \(3, 3\) rotation, got shape \(2, 2\)",
    ),
    (
        "viewpoint (2,)",
        lambda e: e.estimate(CLOUD, CLOUD, viewpoint=[0.0, 1.0]),
        r"viewpoint must be a finite \(3,\) position",
    ),
    (
        "init_translation without init",
        lambda e: e.estimate(CLOUD, CLOUD, init_translation=np.zeros(3)),
        r"init_translation must be a finite \(3,\) vector and needs init",
    ),
    (
        "init a string",
        lambda e: e.estimate(CLOUD, CLOUD, init="eye"),
        r"init must hold real numbers, got dtype <U3",
    ),
    (
        "viewpoint a string",
        lambda e: e.estimate(CLOUD, CLOUD, viewpoint="sensor"),
        r"viewpoint must hold real numbers",
    ),
    (
        "init complex",
        lambda e: e.estimate(CLOUD, CLOUD, init=np.eye(3) + 0j),
        r"init must hold real numbers, got dtype complex128",
    ),
    (
        "batch lengths differ",
        lambda e: e.relative_rotations([CLOUD] * 2, [CLOUD]),
        r"got 2 clouds a but 1 clouds b",
    ),
    ("empty batch", lambda e: e.relative_rotations([], []), r"empty batch of clouds"),
]


@pytest.fixture(scope="module")
def icp():
    return PoseEstimator(method="symmetric_icp")


@pytest.mark.parametrize("name, call, message", CLOUD_CALLS, ids=[row[0] for row in CLOUD_CALLS])
def test_bad_clouds_are_refused(icp, name, call, message):
    with pytest.raises(ValueError, match=message):
        call(icp)


def test_good_clouds_still_register(icp):
    """The checks refuse only bad input: float32 and float64 clouds of large but sane coordinates register."""
    for scale in (1.0, 1e6):
        for dtype in (np.float32, np.float64):
            a = (CLOUD * scale).astype(dtype)
            b = (CLOUD @ QUARTER_TURN.T * scale).astype(dtype)
            rotation = PoseEstimator(method="symmetric_icp").estimate(a, b, init=QUARTER_TURN).rotation
            np.testing.assert_allclose(rotation, QUARTER_TURN, atol=1e-3)
