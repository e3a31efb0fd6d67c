"""CHER: Constrained Hindsight Experience Replay for Stable-Baselines3."""

from sb3_cher.cher.buffers import CostDictReplayBufferSamples, CostHerReplayBuffer
from sb3_cher.cher.cher import CHER
from sb3_cher.cher.lagrange import LagrangeMultiplier
from sb3_cher.cher.policies import CHERPolicy, MultiInputPolicy

__all__ = [
    "CHER",
    "CHERPolicy",
    "CostDictReplayBufferSamples",
    "CostHerReplayBuffer",
    "LagrangeMultiplier",
    "MultiInputPolicy",
]
