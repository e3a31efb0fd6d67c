"""Train the relative-rotation PointNet (``sb3-cher train-pose``, ``python -m sb3_cher.perception.train``).

Pairs are generated on the fly from the train split of
:func:`~sb3_cher.perception.objects.default_object_split` (split by object). The loss is the
geodesic loss of Eq. 16 plus a weighted cross-entropy of the classification head (on ``P_c``, or on the
pooled global features with ``model: {classifier_input: pooled}``).
TensorBoard logs, periodic checkpoints (model, optimiser, scheduler, step and generator state) and
``--resume`` make long runs restartable; the final weights go to ``OUTPUT/pose_estimator.pt`` in the
format :meth:`PoseEstimator.pretrained` loads.

``trainable: [classifier]`` trains the class head alone on top of frozen initial weights (head-only
training): the frozen layers keep their weights, batch-norm statistics and eval mode, so every rotation
the network outputs stays bitwise what it was, which the run checks on its unseen evaluation set before
it writes the weights. The head's input is then a fixed function of the pair, so ``head_pool_pairs``
pairs can be drawn and encoded once and each step's batch taken from that pool.

Example::

    python -m sb3_cher.perception.train --config zoo_configs/pose_estimator.yml --seed 0 --output runs/pose
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import platform
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml
from torch.nn import functional as F

from sb3_cher.perception.estimator import save_weights
from sb3_cher.perception.objects import ObjectSet, default_object_split
from sb3_cher.perception.pointnet import PointNetConfig, RelativeRotationNet
from sb3_cher.perception.rotations import geodesic_loss
from sb3_cher.perception.sampling import PairBatch, PairGenerator, RotationDistribution
from sb3_cher.perception.views import ViewConfig, ViewPairGenerator

VIEWS = ("full_surface", "partial")
#: :class:`TrainConfig` keys given as YAML lists and held as tuples.
TUPLE_KEYS = ("noise_std", "rotation_weights", "rotation_max_deg", "named_test", "trainable", "init_exclude")
#: The :class:`TrainConfig` keys that decide the pairs of a head-only pool (with the seed; the frozen
#: weights' digest stands for the network that encodes them).
POOL_KEYS = (
    "head_pool_pairs",
    "num_points",
    "noise_std",
    "rotation_weights",
    "rotation_max_deg",
    "n_random_train",
    "n_random_test",
    "named_test",
    "views",
    "view",
    "partial_fraction",
)


@dataclass
class TrainConfig:
    """Training settings (the keys of ``zoo_configs/pose_estimator.yml``).

    :param steps: gradient steps.
    :param batch_size: pairs per step.
    :param learning_rate: Adam learning rate at the start (cosine decay to ``final_learning_rate``).
    :param classification_weight: weight of the cross-entropy term next to the geodesic loss.
    :param num_points: points per frame.
    :param noise_std: point-noise range ``[low, high]`` (drawn per pair), in object RMS radii.
    :param rotation_weights: mixture weights of the relative-rotation magnitudes.
    :param rotation_max_deg: upper angle of each mixture component (180 = uniform over SO(3)).
    :param n_random_train: ``random_urdfs`` objects in the train split.
    :param n_random_test: ``random_urdfs`` objects held out for evaluation.
    :param named_test: named pybullet_data objects held out for evaluation.
    :param eval_pairs: size of each fixed evaluation set.
    :param eval_every: steps between evaluations (and TensorBoard eval scalars).
    :param checkpoint_every: steps between checkpoints.
    :param log_every: steps between training scalars.
    :param num_threads: torch CPU threads.
    :param model: :class:`PointNetConfig` fields.
    :param views: ``"full_surface"`` (each frame samples the whole surface, the paper's setting) or
        ``"partial"`` (self-occluded views from one sensor, :mod:`sb3_cher.perception.views`).
    :param view: :class:`~sb3_cher.perception.views.ViewConfig` fields for ``"partial"``.
    :param partial_fraction: with ``"partial"``, the share of pairs that are partial views; the rest
        sample the whole surface (so the paper's setting stays covered).
    :param init_weights: start from these weights: a path, ``"pretrained"`` (the shipped file) or
        ``"pretrained:NAME"`` (file ``NAME`` among the shipped ones, which stays fixed when a newer
        default is shipped);
        parameters the file lacks (e.g. new refinement iterations) keep their initial values.
    :param refine_loss_starts: starting poses whose refinement iterations enter the loss (1: the
        first estimate; 2: also the correspondence branch alone; 3: also the identity).
    :param first_loss_weight: weight of the first estimate's geodesic loss next to the iterations'
        (iteration ``k`` of ``K`` weighs ``k / K``).
    :param trainable: the parts of the network that train, by top-level name of
        :class:`~sb3_cher.perception.pointnet.RelativeRotationNet` (``encoder``, ``descriptor``,
        ``latent``, ``rotation_head``, ``classifier``, ...); the rest is frozen (no gradient, batch-norm
        statistics and dropout as loaded). ``None``: everything trains. Needs ``init_weights``.
        ``[classifier]`` is head-only training: only the cross-entropy term is computed, and the
        rotation outputs of the initial weights are kept exactly.
    :param init_exclude: parts (top-level names, as ``trainable``) that keep their fresh initial values
        (seeded by the run's seed) instead of ``init_weights``' values, e.g. ``[classifier]`` to learn a
        class head anew. Needs ``init_weights``.
    :param head_pool_pairs: head-only training: draw this many pairs once, compute the head's input
        (``P_c`` or the pooled features) with the frozen network once, and take each step's batch from
        that pool (0: fresh pairs every step, one frozen forward pass per pair per step).
    :param label_smoothing: label smoothing of the cross-entropy.
    """

    steps: int = 3000
    batch_size: int = 32
    learning_rate: float = 1e-3
    final_learning_rate: float = 1e-5
    weight_decay: float = 0.0
    classification_weight: float = 0.1
    num_points: int = 128
    noise_std: tuple[float, float] = (0.0, 0.02)
    rotation_weights: tuple[float, ...] = (0.5, 0.25, 0.25)
    rotation_max_deg: tuple[float, ...] = (12.0, 60.0, 180.0)
    n_random_train: int = 100
    n_random_test: int = 40
    named_test: tuple[str, ...] = ("bunny", "mug", "stone")
    eval_pairs: int = 256
    eval_every: int = 500
    checkpoint_every: int = 500
    log_every: int = 50
    num_threads: int = 1
    model: dict = field(default_factory=dict)
    views: str = "full_surface"
    view: dict = field(default_factory=dict)
    partial_fraction: float = 1.0
    init_weights: str | None = None
    refine_loss_starts: int = 2
    first_loss_weight: float = 0.5
    trainable: tuple[str, ...] | None = None
    init_exclude: tuple[str, ...] = ()
    head_pool_pairs: int = 0
    label_smoothing: float = 0.0

    def __post_init__(self) -> None:
        if self.views not in VIEWS:
            raise ValueError(f"views must be one of {VIEWS}, got {self.views!r}")
        if self.refine_loss_starts not in (1, 2, 3):
            raise ValueError(f"refine_loss_starts must be 1, 2 or 3, got {self.refine_loss_starts}")
        if not 0.0 <= self.partial_fraction <= 1.0:
            raise ValueError(f"partial_fraction must be in [0, 1], got {self.partial_fraction}")
        ViewConfig(**self.view)  # unknown or bad view keys fail here, not at the first batch
        if self.trainable is not None:
            names = self.trainable
            if isinstance(names, str) or not names or not all(isinstance(n, str) for n in names):
                raise ValueError(f"trainable must be a non-empty list of part names, got {names!r}")
            if len(set(names)) != len(names):
                raise ValueError(f"trainable names a part twice: {list(names)}")
            if self.init_weights is None:
                raise ValueError(
                    "trainable freezes part of the network, which needs init_weights (freezing "
                    "randomly initialised layers trains nothing useful)"
                )
        if isinstance(self.init_exclude, str) or not all(isinstance(n, str) for n in self.init_exclude):
            raise ValueError(f"init_exclude must be a list of part names, got {self.init_exclude!r}")
        if self.init_exclude and self.init_weights is None:
            raise ValueError("init_exclude names parts not to copy from init_weights, which is not set")
        if self.head_pool_pairs < 0:
            raise ValueError(f"head_pool_pairs must be >= 0, got {self.head_pool_pairs}")
        if self.head_pool_pairs > 0 and not self.head_only:
            raise ValueError(
                "head_pool_pairs needs head-only training (trainable: [classifier]): with any other part "
                f"training, P_c changes every step; trainable is {self.trainable!r}"
            )
        if self.head_only and not self.classification_weight > 0:
            raise ValueError(
                "head-only training (trainable: [classifier]) needs classification_weight > 0, "
                f"got {self.classification_weight}"
            )
        if not 0.0 <= self.label_smoothing < 1.0:
            raise ValueError(f"label_smoothing must be in [0, 1), got {self.label_smoothing}")

    @property
    def head_only(self) -> bool:
        """Whether only the classification head trains (the rotation path is frozen)."""
        return self.trainable is not None and tuple(self.trainable) == ("classifier",)

    def pair_generator(self, objects: ObjectSet, noise_std, seed: int) -> PairGenerator | ViewPairGenerator:
        """The generator of training (or evaluation) pairs these settings describe."""
        rotations = RotationDistribution(self.rotation_weights, self.rotation_max_deg)
        if self.views == "partial":
            return ViewPairGenerator(
                objects,
                rotations,
                self.num_points,
                noise_std,
                ViewConfig(**self.view),
                seed=seed,
                partial_fraction=self.partial_fraction,
            )
        return PairGenerator(objects, rotations, self.num_points, noise_std, seed=seed)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        with open(path) as handle:
            values = yaml.safe_load(handle) or {}
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown keys in {path}: {sorted(unknown)}")
        for key in TUPLE_KEYS:
            if isinstance(values.get(key), list):  # anything else reaches the checks as it is
                values[key] = tuple(values[key])
        return cls(**values)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


def _evaluation_set(objects: ObjectSet, config: TrainConfig, seed: int) -> PairBatch:
    generator = config.pair_generator(objects, 0.01, seed)
    if isinstance(generator, ViewPairGenerator):
        generator.partial_fraction = 1.0  # evaluate on partial views only
    return generator.sample(config.eval_pairs)


def rotation_loss(
    model: RelativeRotationNet, batch: PairBatch, config: TrainConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``(training loss of the rotation, the output's geodesic error (B,), class logits)``.

    Without refinement iterations: the geodesic loss of the network's estimate (Eq. 16). With them:
    ``first_loss_weight`` times the first estimate's loss plus, for each of ``refine_loss_starts``
    starting poses, iteration ``k`` of ``K`` weighted ``k / K`` (later iterations matter more)."""
    target = torch.from_numpy(batch.rotation)
    first, iterates, _, logits = model.iterates(
        torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b), starts=config.refine_loss_starts
    )
    if not iterates:
        errors = geodesic_loss(first, target, reduction="none")
        return errors.mean(), errors.detach(), logits
    loss = config.first_loss_weight * geodesic_loss(first, target)
    target_h = target.unsqueeze(1).expand(-1, iterates[0].shape[1], 3, 3)
    count = len(iterates)
    for k, rotation in enumerate(iterates, start=1):
        loss = loss + (k / count) * geodesic_loss(rotation, target_h)
    errors = geodesic_loss(iterates[-1][:, 0], target, reduction="none")
    return loss, errors.detach(), logits


@contextmanager
def eval_mode(model: torch.nn.Module) -> Iterator[None]:
    """Eval mode inside the block; afterwards every module's own mode as it was (``model.train()`` would
    put the frozen parts of a head-only run in training mode, where batch norm updates its statistics)."""
    modes = [(module, module.training) for module in model.modules()]
    model.eval()
    try:
        yield
    finally:
        for module, training in modes:
            module.training = training


@torch.no_grad()
def evaluate(model: RelativeRotationNet, batch: PairBatch, with_classes: bool) -> dict[str, float]:
    """Median / p90 angular error (deg) and, if ``with_classes``, classification accuracy on ``batch``."""
    with eval_mode(model):
        rotation, logits, _ = model(torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b))
    errors = torch.rad2deg(
        geodesic_loss(rotation, torch.from_numpy(batch.rotation), reduction="none")
    ).numpy()
    metrics = {
        "median_error_deg": float(np.median(errors)),
        "p90_error_deg": float(np.percentile(errors, 90)),
    }
    if with_classes and logits is not None:
        predicted = logits.argmax(dim=1).numpy()
        metrics["accuracy"] = float(np.mean(predicted == batch.class_id))
    return metrics


def network_parts(model: RelativeRotationNet) -> list[str]:
    """Top-level names of ``model``'s parts, the names ``TrainConfig.trainable`` takes."""
    modules = [name for name, _ in model.named_children()]
    return modules + [name for name, _ in model.named_parameters(recurse=False)]


def freeze_parts(model: RelativeRotationNet, trainable: tuple[str, ...] | None) -> list[str]:
    """Stop the gradient of every part not in ``trainable``; return the frozen parts' names.

    :raises ValueError: if ``trainable`` names a part the network does not have.
    """
    if trainable is None:
        return []
    parts = network_parts(model)
    unknown = sorted(set(trainable) - set(parts))
    if unknown:
        raise ValueError(f"trainable names parts this network does not have: {unknown}; its parts: {parts}")
    for name, parameter in model.named_parameters():
        if name.split(".", 1)[0] not in trainable:
            parameter.requires_grad_(False)
    return [name for name in parts if name not in trainable]


def set_training_mode(model: RelativeRotationNet, frozen: list[str]) -> None:
    """Training mode for the parts that train; eval mode for the frozen ones, whose batch norm would
    otherwise update its running statistics (and so change the rotation outputs) in every forward pass."""
    model.train()
    for name in frozen:
        part = getattr(model, name)
        if isinstance(part, torch.nn.Module):
            part.eval()


@torch.no_grad()
def frozen_class_input(model: RelativeRotationNet, batch: PairBatch) -> torch.Tensor:
    """The class head's input ``(B, features)`` for ``batch`` (``P_c`` or the pooled global features,
    :attr:`~sb3_cher.perception.pointnet.PointNetConfig.classifier_input`), without the refinement
    iterations (the head does not need them). With the rotation path frozen in eval mode it is a fixed
    function of the pair."""
    return model.class_features(torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b))


def encode_pairs(
    model: RelativeRotationNet, generator: PairGenerator, count: int, chunk: int = 256
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(class head inputs (count, features), class ids (count,))`` of ``count`` fresh pairs of
    ``generator`` (:func:`frozen_class_input`)."""
    latents, class_ids = [], []
    for start in range(0, count, chunk):
        batch = generator.sample(min(chunk, count - start))
        latents.append(frozen_class_input(model, batch))
        class_ids.append(torch.from_numpy(batch.class_id))
    return torch.cat(latents), torch.cat(class_ids)


def _head_pool(
    model: RelativeRotationNet, generator: PairGenerator, config: TrainConfig, seed: int, path: Path
) -> tuple[torch.Tensor, torch.Tensor]:
    """The head-only pool: read from ``path`` when a run with the same pairs and frozen weights wrote it
    (a resumed run, or a rerun with other head settings), otherwise drawn from ``generator`` (fresh from
    its seed) and written there."""
    key = {name: value for name, value in config.to_dict().items() if name in POOL_KEYS}
    key["seed"] = seed
    key["frozen_weights_sha256"] = _frozen_digest(model)  # "pretrained" may name another file later
    key["classifier_input"] = model.config.classifier_input  # what the pool holds per pair
    if path.is_file():
        saved = torch.load(path, map_location="cpu", weights_only=True)
        if saved.get("key") == json.dumps(key, sort_keys=True):
            print(f"head pool of {len(saved['class_id'])} pairs read from {path}", flush=True)
            return saved["latent"], saved["class_id"]
        print(f"{path} was drawn with other settings: drawing the pool again", flush=True)
    latent, class_id = encode_pairs(model, generator, config.head_pool_pairs)
    torch.save({"latent": latent, "class_id": class_id, "key": json.dumps(key, sort_keys=True)}, path)
    return latent, class_id


def _frozen_digest(model: RelativeRotationNet) -> str:
    """SHA-256 of the weights and buffers outside the class head (what ``P_c`` depends on)."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        if not name.startswith("classifier."):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


@torch.no_grad()
def class_accuracy(model: RelativeRotationNet, latent: torch.Tensor, class_id: torch.Tensor) -> float:
    """Accuracy of the class head (in eval mode) on encoded pairs."""
    with eval_mode(model.classifier):
        return float((model.classifier(latent).argmax(dim=1) == class_id).float().mean())


@torch.no_grad()
def network_rotations(model: RelativeRotationNet, batch: PairBatch) -> torch.Tensor:
    """The network's output rotations ``(B, 3, 3)`` on ``batch`` in eval mode (inference)."""
    with eval_mode(model):
        rotation, _, _ = model(torch.from_numpy(batch.cloud_a), torch.from_numpy(batch.cloud_b))
    return rotation


def train(
    config: TrainConfig, seed: int, output: Path, tensorboard_log: Path | None, resume: Path | None
) -> Path:
    """Run training; return the path of the final weights."""
    from torch.utils.tensorboard import SummaryWriter

    torch.set_num_threads(config.num_threads)
    torch.manual_seed(seed)
    output.mkdir(parents=True, exist_ok=True)
    train_objects, test_objects = default_object_split(
        config.n_random_train, config.n_random_test, config.named_test
    )
    model_config = PointNetConfig.from_dict({**config.model, "num_classes": train_objects.num_classes})
    model = RelativeRotationNet(model_config)
    frozen = freeze_parts(model, config.trainable)
    if config.init_weights is not None and resume is None:
        _load_initial_weights(model, config.init_weights, exclude=config.init_exclude)
    optimizer = torch.optim.Adam(
        [p for p in model.parameters() if p.requires_grad],
        lr=config.learning_rate,
        weight_decay=config.weight_decay,
    )
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
        optimizer, config.steps, eta_min=config.final_learning_rate
    )
    generator = config.pair_generator(train_objects, config.noise_std, seed)
    # Fixed evaluation sets: unseen objects for rotation, fresh samples of the train objects for classes.
    eval_unseen = _evaluation_set(test_objects, config, seed=10_000 + seed)
    eval_classes = _evaluation_set(train_objects, config, seed=20_000 + seed)

    step = 0
    elapsed_before = 0.0  # training time of the run being resumed
    if resume is not None:
        checkpoint = torch.load(resume, map_location="cpu", weights_only=False)
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        generator.rng = pickle.loads(checkpoint["generator"])
        torch.set_rng_state(checkpoint["torch_rng"])
        step = int(checkpoint["step"])
        elapsed_before = float(checkpoint.get("elapsed_s", 0.0))
        print(f"resumed from {resume} at step {step}")
    writer = SummaryWriter(str(tensorboard_log)) if tensorboard_log is not None else None

    def save_checkpoint() -> Path:
        path = output / "checkpoint.pt"
        torch.save(
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "generator": pickle.dumps(generator.rng),
                "torch_rng": torch.get_rng_state(),
                "step": step,
                "config": config.to_dict(),
                "seed": seed,
                "elapsed_s": round(elapsed_before + time.time() - start, 1),
            },
            path,
        )
        return path

    start = time.time()
    head_pool = rotations_before = None
    eval_encoded: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
    if config.head_only:
        set_training_mode(model, frozen)  # frozen parts in eval mode before any forward pass
        rotations_before = network_rotations(model, eval_unseen)  # must come out the same at the end
        if config.head_pool_pairs > 0:
            # Drawn from a generator of its own (same seed stream, so a resumed run redraws the same pool).
            pool_generator = config.pair_generator(train_objects, config.noise_std, seed)
            head_pool = _head_pool(model, pool_generator, config, seed, output / "head_pool.pt")
        eval_sets = {"heldout_sample_accuracy": eval_classes}
        if config.views == "partial":  # the paper's setting too
            rotations = RotationDistribution(config.rotation_weights, config.rotation_max_deg)
            eval_sets["heldout_full_surface_accuracy"] = PairGenerator(
                train_objects, rotations, config.num_points, 0.01, seed=30_000 + seed
            ).sample(config.eval_pairs)
        for name, batch in eval_sets.items():
            eval_encoded[name] = (frozen_class_input(model, batch), torch.from_numpy(batch.class_id))
    set_training_mode(model, frozen)
    history: list[dict] = []
    from tqdm.auto import tqdm

    # a progress bar with ETA on stderr when it is a terminal; the JSON lines stay on stdout
    progress = tqdm(total=config.steps, initial=step, desc="train-pose", unit="step", disable=None)
    while step < config.steps:
        if config.head_only:
            if head_pool is not None:
                index = torch.randint(len(head_pool[1]), (config.batch_size,))
                latent, class_id = head_pool[0][index], head_pool[1][index]
            else:
                batch = generator.sample(config.batch_size)
                latent, class_id = frozen_class_input(model, batch), torch.from_numpy(batch.class_id)
            class_loss = F.cross_entropy(
                model.classifier(latent), class_id, label_smoothing=config.label_smoothing
            )
            loss = config.classification_weight * class_loss
            output_error = None
        else:
            batch = generator.sample(config.batch_size)
            loss, errors, logits = rotation_loss(model, batch, config)
            output_error = errors.mean()
            class_loss = torch.zeros(())
            if logits is not None and config.classification_weight > 0:
                class_loss = F.cross_entropy(
                    logits, torch.from_numpy(batch.class_id), label_smoothing=config.label_smoothing
                )
                loss = loss + config.classification_weight * class_loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        step += 1
        progress.update(1)
        if writer is not None and step % config.log_every == 0:
            if output_error is not None:
                writer.add_scalar("train/geodesic_loss_deg", float(np.rad2deg(output_error.item())), step)
                rotation_part = loss.item() - config.classification_weight * class_loss.item()
                writer.add_scalar("train/rotation_loss", rotation_part, step)
            writer.add_scalar("train/classification_loss", class_loss.item(), step)
            writer.add_scalar("train/learning_rate", scheduler.get_last_lr()[0], step)
        if step % config.eval_every == 0 or step == config.steps:
            record = {"step": step, "elapsed_s": round(elapsed_before + time.time() - start, 1)}
            if config.head_only:  # the rotation path is frozen: only the head's accuracy moves
                for name, (latent, class_id) in eval_encoded.items():
                    record[name] = round(class_accuracy(model, latent, class_id), 4)
            else:
                unseen = evaluate(model, eval_unseen, with_classes=False)
                classes = evaluate(model, eval_classes, with_classes=True)
                record |= {
                    "unseen_median_deg": round(unseen["median_error_deg"], 3),
                    "unseen_p90_deg": round(unseen["p90_error_deg"], 3),
                    "train_objects_median_deg": round(classes["median_error_deg"], 3),
                    "heldout_sample_accuracy": round(classes.get("accuracy", float("nan")), 4),
                }
                progress.set_postfix(unseen_median_deg=record["unseen_median_deg"], refresh=False)
            history.append(record)
            with progress.external_write_mode():  # the bar steps aside for the line
                print(json.dumps(record), flush=True)
            if writer is not None:
                for name, value in record.items():
                    if name not in ("step", "elapsed_s"):
                        writer.add_scalar(f"eval/{name}", value, step)
        if step % config.checkpoint_every == 0 or step == config.steps:
            save_checkpoint()
    progress.close()
    if writer is not None:
        writer.close()
    extra: dict = {}
    if config.head_only:
        unchanged = torch.equal(rotations_before, network_rotations(model, eval_unseen))
        if not unchanged:
            raise RuntimeError(
                "head-only training changed the network's rotation outputs on the unseen evaluation set; "
                "the weights were not written"
            )
        extra = {
            "trainable": list(config.trainable),
            "frozen": frozen,
            "rotation_outputs_unchanged_on_pairs": len(eval_unseen.class_id),
        }
    weights = _write_weights(
        output,
        model,
        config,
        train_objects,
        test_objects,
        seed=seed,
        steps=step,
        wall_time_s=round(elapsed_before + time.time() - start, 1),
        machine=f"{platform.machine()} {platform.processor() or ''} torch {torch.__version__}".strip(),
        **extra,
    )
    (output / "history.json").write_text(json.dumps(history, indent=1))
    print(f"saved {weights}")
    return weights


def _load_initial_weights(model: RelativeRotationNet, source: str, exclude: tuple[str, ...] = ()) -> None:
    """Copy every parameter of ``source`` (a weights file, or ``"pretrained"``) whose name and shape
    match, except those of the parts in ``exclude``; report what was left at its initial value.

    :raises ValueError: if ``exclude`` names a part the network does not have.
    """
    parts = network_parts(model)
    unknown = sorted(set(exclude) - set(parts))
    if unknown:
        raise ValueError(f"init_exclude names parts the network does not have: {unknown}; its parts: {parts}")
    from sb3_cher.perception.estimator import pretrained_weights_path, read_weights_payload

    if source == "pretrained":
        path = pretrained_weights_path()
    elif source.startswith("pretrained:"):
        path = pretrained_weights_path().with_name(source.split(":", 1)[1])
    else:
        path = Path(source)
    payload = read_weights_payload(path)  # checked: digest of a shipped file, format, finite weights
    own = model.state_dict()
    loaded = {
        k: v
        for k, v in payload["state_dict"].items()
        if k in own and own[k].shape == v.shape and k.split(".", 1)[0] not in exclude
    }
    model.load_state_dict(loaded, strict=False)
    fresh = sorted(set(own) - set(loaded))
    print(json.dumps({"init_weights": str(path), "loaded": len(loaded), "initial": fresh}), flush=True)


def _write_weights(output: Path, model, config, train_objects, test_objects, **record) -> Path:
    """Write ``OUTPUT/pose_estimator.pt`` with the record of how it was made (``record`` entries)."""
    model.eval()
    weights = output / "pose_estimator.pt"
    save_weights(
        weights,
        model,
        train_objects.class_names,
        config=config.to_dict(),
        train_objects=train_objects.class_names,
        test_objects=test_objects.class_names,
        **record,
    )
    return weights


def export_checkpoint(checkpoint_path: Path, output: Path) -> Path:
    """Write ``OUTPUT/pose_estimator.pt`` from a training checkpoint (e.g. of an interrupted run)."""
    checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
    values = dict(checkpoint["config"])
    for key in TUPLE_KEYS:
        if values.get(key) is not None:
            values[key] = tuple(values[key])
    config = TrainConfig(**values)
    train_objects, test_objects = default_object_split(
        config.n_random_train, config.n_random_test, config.named_test
    )
    model = RelativeRotationNet(
        PointNetConfig.from_dict({**config.model, "num_classes": train_objects.num_classes})
    )
    model.load_state_dict(checkpoint["model"])
    output.mkdir(parents=True, exist_ok=True)
    weights = _write_weights(
        output,
        model,
        config,
        train_objects,
        test_objects,
        seed=checkpoint["seed"],
        steps=int(checkpoint["step"]),
        planned_steps=config.steps,
        wall_time_s=checkpoint.get("elapsed_s"),
        exported_from=str(checkpoint_path),
    )
    print(f"saved {weights} (step {checkpoint['step']} of {config.steps})")
    return weights


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-cher train-pose", description="Train the PointNet relative-rotation estimator (Module II)."
    )
    parser.add_argument("--config", type=Path, default=None, help="YAML with TrainConfig keys")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=Path("runs/pose_estimator"), help="output folder")
    parser.add_argument("--tensorboard-log", type=Path, default=None, help="TensorBoard log folder")
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint.pt to resume from")
    parser.add_argument("--steps", type=int, default=None, help="override the config's number of steps")
    parser.add_argument(
        "--export", type=Path, default=None, help="only write OUTPUT/pose_estimator.pt from this checkpoint"
    )
    return parser


def train_pose_main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.export is not None:
        if not args.export.is_file():
            raise ValueError(f"--export checkpoint {args.export} does not exist")
        export_checkpoint(args.export, args.output)
        return 0
    config = TrainConfig.from_yaml(args.config) if args.config is not None else TrainConfig()
    if args.steps is not None:
        if args.steps <= 0:
            raise ValueError(f"--steps must be positive, got {args.steps}")
        config.steps = args.steps
    if args.resume is not None and not args.resume.is_file():
        raise ValueError(f"--resume checkpoint {args.resume} does not exist")
    train(config, args.seed, args.output, args.tensorboard_log, args.resume)
    return 0


if __name__ == "__main__":
    sys.exit(train_pose_main())
