"""The NeurIPS 2019 Learn to Move walker (``L2MWalkAround-v0``) on MuJoCo.

The observation names and the target field load with NumPy and Gymnasium only; the environment (and
MuJoCo) loads on first use of ``L2MWalkAroundEnv``.
"""

from importlib import import_module
from typing import Any

from sb3_d4td3.envs.l2m.observation import (
    ACTION_NAMES,
    BODY_OBS_NAMES,
    COMPACT_OBS_NAMES,
    OBS_NAMES,
    dict_to_obs,
    obs_index,
    obs_to_dict,
)

__all__ = [
    "ACTION_NAMES",
    "BODY_OBS_NAMES",
    "COMPACT_OBS_NAMES",
    "OBS_NAMES",
    "L2MWalkAroundEnv",
    "dict_to_obs",
    "obs_index",
    "obs_to_dict",
]


def __getattr__(name: str) -> Any:
    if name == "L2MWalkAroundEnv":
        return import_module("sb3_d4td3.envs.l2m.env").L2MWalkAroundEnv
    raise AttributeError(f"module 'sb3_d4td3.envs.l2m' has no attribute {name!r}")
