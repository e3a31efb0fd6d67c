"""Head-only training of the class head (``train-pose`` with ``trainable: [classifier]``): the rotation
path of the initial weights is left exactly as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml

from sb3_cher.perception.estimator import load_weights
from sb3_cher.perception.objects import default_object_split
from sb3_cher.perception.pointnet import InferenceRotationNet, PointNetConfig
from sb3_cher.perception.sampling import PairGenerator, RotationDistribution
from sb3_cher.perception.train import TrainConfig, train_pose_main
from sb3_cher.perception.views import ViewPairGenerator
from sb3_cher.zoo_configs import config_path

TINY = {
    "batch_size": 8,
    "n_random_train": 3,
    "n_random_test": 2,
    "named_test": ["bunny"],
    "eval_pairs": 16,
    "eval_every": 3,
    "checkpoint_every": 3,
    "log_every": 1,
    "views": "partial",
    "partial_fraction": 0.5,
    "view": {"grid": 16},
    "model": {
        "encoder_channels": [16, 32, 32],
        "latent_dims": [32, 32],
        "head_hidden": 16,
        "descriptor_channels": [8, 16, 16],
        "refine_iterations": 1,
    },
}


def _run(tmp_path, name: str, **config) -> tuple:
    path = tmp_path / f"{name}.yml"
    path.write_text(yaml.safe_dump({**TINY, **config}))
    output = tmp_path / name
    args = ["--config", str(path), "--seed", "3", "--output", str(output)]
    assert train_pose_main(args) == 0
    return output, args


def _rotations(weights, batches) -> torch.Tensor:
    model, _, _ = load_weights(weights)
    with torch.inference_mode():
        outputs = [model(torch.from_numpy(b.cloud_a), torch.from_numpy(b.cloud_b))[0] for b in batches]
    return torch.cat(outputs)


@pytest.fixture(scope="module")
def pairs():
    """200 fresh pairs of the tiny split's objects: 100 partial views, 100 full-surface."""
    train_objects, test_objects = default_object_split(3, 2, ("bunny",))
    view = ViewPairGenerator(train_objects, RotationDistribution(), 128, 0.01, seed=99, partial_fraction=1.0)
    full = PairGenerator(test_objects, RotationDistribution(), 128, 0.01, seed=98)
    return [view.sample(100), full.sample(100)]


def test_head_only_training_leaves_the_rotation_path_unchanged(tmp_path, pairs):
    start, _ = _run(tmp_path, "start", steps=3)
    initial = start / "pose_estimator.pt"
    head, args = _run(
        tmp_path,
        "head",
        steps=6,
        learning_rate=0.01,
        init_weights=str(initial),
        trainable=["classifier"],
        init_exclude=["classifier"],  # a fresh head, as the shipped recipe
        head_pool_pairs=40,
        label_smoothing=0.1,
    )
    trained = head / "pose_estimator.pt"
    before = torch.load(initial, weights_only=True)["state_dict"]
    after, metadata = (lambda p: (p["state_dict"], p["metadata"]))(torch.load(trained, weights_only=True))
    outside = [k for k in before if not k.startswith("classifier.")]
    assert any("running_mean" in k for k in outside)  # batch-norm statistics are among them
    assert all(torch.equal(before[k], after[k]) for k in outside)
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("classifier."))
    assert torch.equal(_rotations(initial, pairs), _rotations(trained, pairs))  # bitwise, 200 pairs
    assert metadata["trainable"] == ["classifier"] and "encoder" in metadata["frozen"]
    assert metadata["rotation_outputs_unchanged_on_pairs"] == TINY["eval_pairs"]
    history = (head / "history.json").read_text()
    assert "heldout_full_surface_accuracy" in history and "heldout_sample_accuracy" in history
    # A resumed run reads the pool it drew instead of drawing it again, and keeps training the head.
    assert (head / "head_pool.pt").is_file()
    pool = torch.load(head / "head_pool.pt", weights_only=True)
    assert pool["latent"].shape == (40, 32) and pool["class_id"].shape == (40,)
    assert train_pose_main([*args, "--resume", str(head / "checkpoint.pt"), "--steps", "9"]) == 0
    resumed = torch.load(head / "checkpoint.pt", weights_only=False)["model"]
    assert resumed.keys() == after.keys() and all(torch.equal(before[k], resumed[k]) for k in outside)


def test_a_pooled_feature_head_trains_on_a_latent_heads_weights_and_keeps_the_rotations(tmp_path, pairs):
    """A head that reads the max- and mean-pooled global features (``classifier_input: pooled``) learned
    on top of weights whose head read ``P_c``: rotations bitwise those of the initial weights, a pool of
    the pooled features, and the inference twin's logits those of the module."""
    start, _ = _run(tmp_path, "start", steps=3)
    initial = start / "pose_estimator.pt"
    pooled_model = {**TINY["model"], "classifier_input": "pooled"}
    head, _ = _run(
        tmp_path,
        "pooled",
        steps=4,
        init_weights=str(initial),
        trainable=["classifier"],
        init_exclude=["classifier"],
        head_pool_pairs=24,
        model=pooled_model,
    )
    trained = head / "pose_estimator.pt"
    assert torch.equal(_rotations(initial, pairs), _rotations(trained, pairs))  # bitwise, 200 pairs
    model, _, _ = load_weights(trained)
    assert model.config.classifier_input == "pooled"
    # max and mean of the encoder's (32) and the invariant branch's (16) features of both clouds
    features = 2 * (2 * 32 + 2 * 16)
    assert model.classifier[0][0].in_features == features
    pool = torch.load(head / "head_pool.pt", weights_only=True)
    assert pool["latent"].shape == (24, features)
    a, b = torch.from_numpy(pairs[0].cloud_a[:8]), torch.from_numpy(pairs[0].cloud_b[:8])
    with torch.inference_mode():
        expected = model(a, b)[1]
    twin = InferenceRotationNet(model)
    assert torch.allclose(twin(a, b)[1], expected, atol=1e-4 * (1 + expected.abs().max()))
    assert torch.allclose(twin.class_logits(a, b), expected, atol=1e-4 * (1 + expected.abs().max()))
    assert twin(a, b, classify=False)[1] is None


def test_an_unknown_classifier_input_is_refused():
    with pytest.raises(ValueError, match="classifier_input must be one of"):
        PointNetConfig(classifier_input="global")


def test_training_more_than_the_head_changes_the_rotations(tmp_path, pairs):
    """The control of the test above: the comparison sees a change when a rotation-path part trains."""
    start, _ = _run(tmp_path, "start", steps=3)
    initial = start / "pose_estimator.pt"
    both, _ = _run(tmp_path, "both", steps=3, init_weights=str(initial), trainable=["classifier", "latent"])
    rotations = _rotations(initial, pairs), _rotations(both / "pose_estimator.pt", pairs)
    assert not torch.equal(*rotations)
    assert np.isfinite(rotations[1].numpy()).all()


@pytest.mark.parametrize(
    "values, message",
    [
        ({"trainable": ["classifer"], "init_weights": "pretrained"}, r"does not have: \['classifer'\]"),
        ({"trainable": ["classifier"]}, "needs init_weights"),
        ({"trainable": "classifier", "init_weights": "pretrained"}, "non-empty list"),
        ({"trainable": [], "init_weights": "pretrained"}, "non-empty list"),
        ({"trainable": ["classifier", "classifier"], "init_weights": "pretrained"}, "twice"),
        ({"head_pool_pairs": 64}, "needs head-only training"),
        ({"head_pool_pairs": -1}, "head_pool_pairs must be >= 0"),
        (
            {"trainable": ["classifier"], "init_weights": "pretrained", "classification_weight": 0.0},
            "classification_weight > 0",
        ),
        ({"label_smoothing": 1.0}, r"label_smoothing must be in \[0, 1\)"),
        ({"init_exclude": ["classifier"]}, "init_weights, which is not set"),
        ({"init_exclude": ["head"], "init_weights": "pretrained"}, r"does not have: \['head'\]"),
    ],
)
def test_bad_head_only_settings_are_refused(tmp_path, values, message):
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump({**TINY, "steps": 1, **values}))
    with pytest.raises(ValueError, match=message):
        train_pose_main(["--config", str(path), "--output", str(tmp_path / "run")])


@pytest.mark.parametrize("name", ["pose_estimator_head.yml", "pose_estimator_head_pooled.yml"])
def test_the_committed_head_configs_are_head_only(name):
    config = TrainConfig.from_yaml(config_path(name))
    assert config.head_only and config.head_pool_pairs > 0 and config.init_weights is not None
    assert PointNetConfig.from_dict(config.model).classifier_input in ("latent", "pooled")
