"""Nested ``Dict`` observations for SB3, which accepts only flat ``Dict`` spaces of leaves with at least one dimension.

:class:`FlattenNestedDict` turns ``{"pelvis": {"height": 0.9, "vel": [...]}, ...}`` into
``{"pelvis/height": [0.9], "pelvis/vel": [...], ...}``: keys joined with ``"/"`` (``torch.nn.ModuleDict``, which
SB3's ``CombinedExtractor`` uses, refuses ``"."``), scalar ``Box`` leaves reshaped to ``(1,)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

SEPARATOR = "/"


def is_nested_dict(space: spaces.Space | None) -> bool:
    """Whether ``space`` is a ``Dict`` space with a ``Dict`` inside (or a scalar ``Box`` leaf, which SB3 cannot use)."""
    return isinstance(space, spaces.Dict) and any(
        isinstance(sub, spaces.Dict) or (isinstance(sub, spaces.Box) and sub.shape == ()) for sub in space.spaces.values()
    )


def flatten_dict_space(space: spaces.Dict, prefix: str = "") -> spaces.Dict:
    """The flat ``Dict`` space of a nested one: one key per leaf, scalar ``Box`` leaves as shape ``(1,)``.

    :param space: a (possibly nested) ``Dict`` space
    :param prefix: prefix of the keys (used by the recursion)
    """
    leaves: dict[str, spaces.Space] = {}
    for key, sub in space.spaces.items():
        name = f"{prefix}{key}"
        if SEPARATOR in str(key):
            raise ValueError(f"observation key {name!r} contains {SEPARATOR!r}, which joins the flattened keys")
        if isinstance(sub, spaces.Dict):
            leaves.update(flatten_dict_space(sub, name + SEPARATOR).spaces)
        elif isinstance(sub, spaces.Box) and sub.shape == ():
            leaves[name] = spaces.Box(sub.low.reshape(1), sub.high.reshape(1), (1,), sub.dtype)
        else:
            leaves[name] = sub
    return spaces.Dict(leaves)


def flatten_dict_obs(observation: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    """The flat form of a nested dict observation (the layout of :func:`flatten_dict_space`).

    :param observation: a (possibly nested) dict observation, not batched
    :param prefix: prefix of the keys (used by the recursion)
    """
    flat: dict[str, np.ndarray] = {}
    for key, value in observation.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_dict_obs(value, name + SEPARATOR))
        else:
            value = np.asarray(value)
            flat[name] = value.reshape(1) if value.ndim == 0 else value
    return flat


class FlattenNestedDict(gym.ObservationWrapper):
    """Observations of a nested ``Dict`` space as the flat ``Dict`` of :func:`flatten_dict_space`.

    :param env: environment with a (possibly nested) ``Dict`` observation space
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Dict):
            raise ValueError(f"FlattenNestedDict needs a Dict observation space, got {env.observation_space}")
        self.observation_space = flatten_dict_space(env.observation_space)

    def observation(self, observation: Mapping[str, Any]) -> dict[str, np.ndarray]:
        return flatten_dict_obs(observation)
