"""SB3 TD3 + HerReplayBuffer runs on SpaceRobotDualArm-v0 as it is."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3, HerReplayBuffer

import sb3_cher  # noqa: F401  (registers the IDs)


def test_td3_her_short_run():
    torch.set_num_threads(1)
    env = gym.make("SpaceRobotDualArm-v0")
    model = TD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={
            "n_sampled_goal": 4,
            "goal_selection_strategy": "future",
            "copy_info_dict": True,
        },
        learning_starts=200,
        batch_size=32,
        gradient_steps=1,
        train_freq=(1, "step"),
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
    )
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    buffer = model.replay_buffer
    assert buffer.size() == 300 and buffer.infos[0, 0]["step_index"] == 1
    # relabelled rewards come from env.compute_reward over the whole batch
    batch = buffer.sample(64, env=model.get_vec_normalize_env())
    assert set(np.unique(batch.rewards.numpy())) <= {-1.0, 0.0}
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (12,) and np.all(np.abs(action) <= 1.0)
    env.close()
