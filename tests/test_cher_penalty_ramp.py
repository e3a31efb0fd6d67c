"""``penalty_ramp_success`` and ``penalty_warm_start``: how CHER schedules the cost weight of the actor.

``penalty_ramp_success``: CHER weighs the cost in with the training success rate.

The default that keeps CHER-P from learning "never approach" on goal envs whose hazard lies on the
direct path (benchmarks/results/constrained_goal_envs_defaults.md): before the first successes the
actor is trained as plain HER's, and the full ``penalty_coef`` (or CHER-L's multiplier) applies once
half of the training episodes succeed. Files saved before the option existed load with the
behaviour they were trained with (no ramp).

``penalty_warm_start``: CHER-P weighs the cost by at least 1 for the first two thirds of training,
then by ``penalty_coef``, so it finds the way round a hazard on the direct path before the target
weight applies (docs/algorithms/cher.md). Files saved before the option load without it.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_cher  # noqa: F401  (registers the environments)
from sb3_cher import CHER, CostDDPG, CostTD3
from sb3_cher.cher.cher import DEFAULT_PENALTY_WARM_START
from sb3_cher.pretrained import pretrained_path

POINT = "ConstrainedPointGoal-v0"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(**kwargs) -> CHER:
    return CHER(
        "MultiInputPolicy",
        POINT,
        policy_kwargs=dict(net_arch=[16]),
        buffer_size=1_000,
        learning_starts=100,
        batch_size=32,
        seed=0,
        **kwargs,
    )


def test_cher_ramps_the_penalty_in_by_default_and_cost_td3_does_not():
    assert _model().penalty_ramp_success == 0.5
    assert CostTD3("MultiInputPolicy", POINT, buffer_size=100).penalty_ramp_success is None


@pytest.mark.parametrize(
    ("successes", "ramp_success", "expected"),
    [
        ([0.0] * 10, 0.5, 0.0),
        ([1.0, 0.0, 0.0, 0.0], 0.5, 0.5),  # 25 % success, half of the 50 % of full weight
        ([1.0, 0.0], 0.5, 1.0),
        ([1.0] * 10, 0.5, 1.0),
        ([1.0, 0.0, 0.0, 0.0], 1.0, 0.25),
        ([0.0] * 10, None, 1.0),  # no ramp: the paper's constant lambda_p
        ([], 0.5, 1.0),  # no episode with is_success (an env without it): full weight
    ],
)
def test_penalty_ramp_follows_the_training_success_rate(successes, ramp_success, expected):
    model = _model(penalty_ramp_success=ramp_success)
    model.ep_success_buffer = deque(successes, maxlen=100)
    assert model.penalty_ramp == pytest.approx(expected)


def test_the_lagrangian_multiplier_is_ramped_in_as_well():
    """CHER-L's multiplier grows while the early, exploring episodes exceed the budget: the ramp
    keeps it off the actor until the policy succeeds."""
    model = _model(cost_method="lagrangian", cost_limit=1.0, lagrangian_kwargs=dict(initial_value=2.0))
    model.ep_success_buffer = deque([0.0] * 10, maxlen=100)
    assert model.penalty_ramp == 0.0 and model.lagrange_multiplier == pytest.approx(2.0)
    unpenalised = _actor_after_one_update([0.0] * 10, cost_method="lagrangian", cost_limit=1.0)
    ramped = _actor_after_one_update(
        [0.0] * 10, cost_method="lagrangian", cost_limit=1.0, lagrangian_kwargs=dict(initial_value=2.0)
    )
    assert _same(ramped, unpenalised)


def _actor_after_one_update(successes: list[float], **kwargs) -> list[th.Tensor]:
    """The actor's weights after one actor step on a fixed batch, from the same initial networks."""
    model = _model(**kwargs)
    model.ep_success_buffer = deque(successes, maxlen=100)
    rng = np.random.default_rng(1)
    space = model.observation_space
    obs = {
        key: th.as_tensor(rng.uniform(-1, 1, size=(64, *sub.shape)), dtype=th.float32)
        for key, sub in space.spaces.items()
    }
    model._update_actor(model.policy.normalize_obs(obs))
    return [p.detach().clone() for p in model.actor.parameters()]


def _same(a: list[th.Tensor], b: list[th.Tensor]) -> bool:
    return all(th.equal(x, y) for x, y in zip(a, b))


def test_the_actor_ignores_the_penalty_until_the_policy_succeeds():
    """With no training success the penalised actor takes plain HER's step (lambda_p = 0); once the
    episodes succeed the penalty changes the step."""
    unpenalised = _actor_after_one_update([0.0] * 10, penalty_coef=0.0)
    assert _same(_actor_after_one_update([0.0] * 10, penalty_coef=1.0), unpenalised)
    assert not _same(_actor_after_one_update([1.0] * 10, penalty_coef=1.0), unpenalised)
    # without the ramp the penalty acts from the first update, successes or not
    assert not _same(
        _actor_after_one_update([0.0] * 10, penalty_coef=1.0, penalty_ramp_success=None), unpenalised
    )


@pytest.mark.parametrize("value", [0, 0.0, -0.1, 1.5, math.nan, math.inf, "0.5", True])
def test_penalty_ramp_success_must_be_a_success_rate(value):
    with pytest.raises(ValueError, match=r"penalty_ramp_success must be None or a success rate in \(0, 1\]"):
        _model(penalty_ramp_success=value)


def test_penalty_ramp_success_accepts_numpy_scalars():
    assert _model(penalty_ramp_success=np.float32(0.25)).penalty_ramp_success == 0.25


def _without_attribute(path, name: str) -> io.BytesIO:
    """A copy of a saved model whose ``data`` entry lacks ``name`` (a file saved before it existed)."""
    out = io.BytesIO()
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                del data[name]
                content = json.dumps(data).encode()
            target.writestr(item, content)
    out.seek(0)
    return out


def test_saved_ramp_loads_back_and_older_files_load_without_it(tmp_path):
    env = gym.make(POINT)
    model = _model(penalty_ramp_success=0.25)
    model.save(tmp_path / "ramped")
    assert CHER.load(tmp_path / "ramped", env=env).penalty_ramp_success == 0.25
    # a load-time keyword argument wins, as in SB3
    assert CHER.load(tmp_path / "ramped", env=env, penalty_ramp_success=1.0).penalty_ramp_success == 1.0
    # saved before the option: trained with the full lambda_p from the first update, and loads so
    older = _without_attribute(tmp_path / "ramped.zip", "penalty_ramp_success")
    assert CHER.load(older, env=env).penalty_ramp_success is None


def test_the_shipped_cher_p_keeps_its_constant_penalty():
    """Saved before the ramp existed: its stored hyperparameters win over the new default."""
    with zipfile.ZipFile(pretrained_path("cher-p")) as archive:
        assert "penalty_ramp_success" not in json.loads(archive.read("data"))
    model = sb3_cher.load_pretrained("cher-p")
    assert model.penalty_ramp_success is None and model.penalty_ramp == 1.0


# --------------------------------------------------------------------------------------------------
# penalty_warm_start: a larger cost weight for the first share of training
# --------------------------------------------------------------------------------------------------
def _weights_during(model: CHER, steps: int, reset_num_timesteps: bool = True) -> dict[int, float]:
    """The cost weight of every actor update during ``learn(steps)``, keyed by the env step count."""
    weights: dict[int, float] = {}
    update_actor = model._update_actor

    def recording_update(obs):
        weights[model.num_timesteps] = model.lagrange_multiplier
        return update_actor(obs)

    model._update_actor = recording_update
    model.learn(steps, reset_num_timesteps=reset_num_timesteps)
    del model._update_actor
    return weights


def test_cher_warms_the_penalty_up_by_default_and_cost_td3_does_not():
    assert _model().penalty_warm_start == DEFAULT_PENALTY_WARM_START == (1.0, 2.0 / 3.0)
    assert CostTD3("MultiInputPolicy", POINT, buffer_size=100).penalty_warm_start is None
    assert CostDDPG("MultiInputPolicy", POINT, buffer_size=100).penalty_warm_start is None


@pytest.mark.parametrize(
    ("penalty_coef", "warm_start", "during", "after"),
    [
        (0.25, (1.0, 0.5), 1.0, 0.25),
        (0.5, (2.0, 0.5), 2.0, 0.5),
        (2.0, (1.0, 0.5), 2.0, 2.0),  # never below penalty_coef
        (0.0, (1.0, 0.5), 0.0, 0.0),  # a zero penalty stays zero (the lambda_p = 0 rows)
        (0.25, None, 0.25, 0.25),
    ],
)
def test_the_warm_start_weight_holds_for_its_share_of_training(penalty_coef, warm_start, during, after):
    model = _model(penalty_coef=penalty_coef, penalty_warm_start=warm_start, penalty_ramp_success=None)
    weights = _weights_during(model, 400)  # actor updates from step 101 (learning_starts=100)
    assert {w for step, w in weights.items() if step < 200} == {during}
    assert {w for step, w in weights.items() if step > 200} == {after}


def test_a_continued_run_keeps_the_schedule_of_the_whole_run(tmp_path):
    """``learn(..., reset_num_timesteps=False)`` after a save and load counts progress from the start of
    the run, as SB3's learning-rate schedules do: the weight drops at two thirds of all steps."""
    env = gym.make(POINT)
    model = _model(penalty_coef=0.25, penalty_ramp_success=None)
    first = _weights_during(model, 300)
    assert {w for step, w in first.items() if step < 200} == {1.0}
    assert {w for step, w in first.items() if step > 200} == {0.25}
    model.save(tmp_path / "half")
    model.save_replay_buffer(tmp_path / "half_buffer")
    loaded = CHER.load(tmp_path / "half", env=env)
    loaded.load_replay_buffer(tmp_path / "half_buffer")
    second = _weights_during(loaded, 300, reset_num_timesteps=False)
    assert min(second) > 300 and max(second) == 600
    assert {w for step, w in second.items() if step < 400} == {1.0}
    assert {w for step, w in second.items() if step > 400} == {0.25}


def test_the_lagrangian_ignores_the_warm_start():
    model = _model(cost_method="lagrangian", cost_limit=1.0, lagrangian_kwargs=dict(initial_value=0.3))
    assert model.lagrange_multiplier == pytest.approx(0.3)


@pytest.mark.parametrize(
    "value",
    [
        (1.0, 0.0),
        (1.0, 1.0),
        (-1.0, 0.5),
        (math.nan, 0.5),
        (1.0, math.inf),
        (1.0,),
        (1.0, 0.5, 2),
        "1,0.5",
        1.0,
    ],
)
def test_bad_warm_starts_are_refused(value):
    with pytest.raises(ValueError, match=r"penalty_warm_start must be None or a \(weight, share\) pair"):
        _model(penalty_warm_start=value)


def test_a_warm_start_from_yaml_or_a_saved_file_loads_back_as_a_tuple(tmp_path):
    env = gym.make(POINT)
    model = _model(penalty_warm_start=[2.0, 0.25])  # what YAML gives
    assert model.penalty_warm_start == (2.0, 0.25)
    model.save(tmp_path / "warm")
    assert CHER.load(tmp_path / "warm", env=env).penalty_warm_start == (2.0, 0.25)
    assert CHER.load(tmp_path / "warm", env=env, penalty_warm_start=None).penalty_warm_start is None
    # saved before the option: trained with a constant lambda_p, and loads so
    older = _without_attribute(tmp_path / "warm.zip", "penalty_warm_start")
    assert CHER.load(older, env=env).penalty_warm_start is None


def test_the_shipped_cher_p_keeps_no_warm_start():
    assert sb3_cher.load_pretrained("cher-p").penalty_warm_start is None
