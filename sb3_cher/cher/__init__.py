"""CHER: Constrained Hindsight Experience Replay for Stable-Baselines3, and CostTD3 / CostDDPG."""

from sb3_cher.cher.buffers import (
    CostDictReplayBuffer,
    CostDictReplayBufferSamples,
    CostHerReplayBuffer,
    CostReplayBuffer,
    CostReplayBufferSamples,
)
from sb3_cher.cher.cher import CHER
from sb3_cher.cher.collapse import CollapseMonitor
from sb3_cher.cher.cost_ddpg import CostDDPG
from sb3_cher.cher.cost_td3 import CostTD3
from sb3_cher.cher.lagrange import LagrangeMultiplier
from sb3_cher.cher.policies import CHERPolicy, MlpPolicy, MultiInputPolicy

__all__ = [
    "CHER",
    "CHERPolicy",
    "CollapseMonitor",
    "CostDDPG",
    "CostDictReplayBuffer",
    "CostDictReplayBufferSamples",
    "CostHerReplayBuffer",
    "CostReplayBuffer",
    "CostReplayBufferSamples",
    "CostTD3",
    "LagrangeMultiplier",
    "MlpPolicy",
    "MultiInputPolicy",
]
