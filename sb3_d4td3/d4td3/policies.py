"""Policies for D4TD3 and D4PG: TD3's deterministic actor with an ensemble of quantile critics
(:class:`~sb3_d4td3.d4td3.critics.QuantileCriticEnsemble`), for flat (``MlpPolicy``), image (``CnnPolicy``) and
``Dict`` (``MultiInputPolicy``) observations.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from sb3_d4td3.common.bf16_adam import supports as shadow_step_supports
from sb3_d4td3.common.nested_dict import flatten_dict_obs
from sb3_d4td3.common.precision import (
    MATMUL_LAYERS,
    Bfloat16Copy,
    Bfloat16Shadows,
    autocast,
    check_precision,
    float32_matmuls,
)
from sb3_d4td3.d4td3.checks import check_critic_sizes
from sb3_d4td3.d4td3.critics import BatchedLinear, QuantileCriticEnsemble

__all__ = [
    "BatchedLinear",
    "CnnPolicy",
    "D4TD3Actor",
    "D4TD3Policy",
    "MlpPolicy",
    "MultiInputPolicy",
    "QuantileCriticEnsemble",
]


class D4TD3Actor(Actor):
    """TD3's actor (the same modules and state dict); under bfloat16 autocast its output layer and tanh run in
    float32. In bfloat16, tanh of an input beyond ~3 rounds to exactly 1, where tanh's gradient 1 - y^2 is exactly 0:
    an actor that saturated early (TD3's often does) would never move again (bf16 D4TD3 stalled at 37 on Hopper).
    """

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        device = features.device.type
        if not (th.is_autocast_enabled(device) and len(self.mu) >= 2 and isinstance(self.mu[-1], nn.Tanh)):
            return self.mu(features)
        hidden = self.mu[:-2](features)
        with th.autocast(device, enabled=False):
            return self.mu[-1](self.mu[-2](hidden.float()))  # tanh(h W + b) in float32


class D4TD3Policy(TD3Policy):
    """TD3's policy (actor, actor target) with a :class:`QuantileCriticEnsemble` critic and its target.

    :param observation_space: observation space
    :param action_space: action space
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden layers, a list (actor and critics alike) or ``dict(pi=[...], qf=[...])``;
        default [400, 300] as TD3
    :param activation_fn: activation function
    :param features_extractor_class: features extractor class
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: whether to divide images by 255
    :param optimizer_class: optimizer class (Adam by default)
    :param optimizer_kwargs: optimizer keyword arguments, besides the learning rate; Adam and AdamW get
        ``fused=True`` unless ``fused`` or ``foreach`` is given
    :param n_critics: number of critics (2: twin critics)
    :param n_quantiles: quantiles per critic (1: a plain Q-value per critic)
    :param share_features_extractor: share the features extractor between actor and critics
    :param precision: compute precision of the forward passes, ``"fp32"`` or ``"bf16"`` (see
        :mod:`sb3_d4td3.common.precision`); the weights stay float32 either way
    """

    # TD3Policy's critics are ContinuousCritic; this policy's are the quantile ensemble (the same call interface)
    critic: QuantileCriticEnsemble  # type: ignore[assignment]
    critic_target: QuantileCriticEnsemble  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        n_quantiles: int = 101,
        share_features_extractor: bool = False,
        precision: str = "fp32",
    ):
        self.precision = check_precision(precision)
        n_critics, n_quantiles = check_critic_sizes(n_critics, n_quantiles)
        self.n_quantiles = n_quantiles  # read by make_critic() during TD3Policy.__init__
        optimizer_kwargs = dict(optimizer_kwargs or {})
        if optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"fused", "foreach"} & optimizer_kwargs.keys():
            optimizer_kwargs["fused"] = True  # one pass over the parameters instead of ~10 (same update rule)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> D4TD3Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return D4TD3Actor(**actor_kwargs).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> QuantileCriticEnsemble:  # type: ignore[override]
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return QuantileCriticEnsemble(**critic_kwargs, n_quantiles=self.n_quantiles).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_quantiles=self.n_quantiles, precision=self.precision)
        return data

    def _output_layers(self) -> tuple[str, str]:
        """Name prefixes of the actor's and the critics' output layers (float32 under ``"bf16"``)."""
        return f"mu.{len(self.actor.mu) - 2}.", f"layers.{len(self.critic.layers) - 1}."

    def target_networks(self) -> tuple[nn.Module, nn.Module]:
        """The target actor and critics for a no-grad forward pass under :meth:`autocast`: themselves in ``"fp32"``;
        in ``"bf16"``, :class:`~sb3_d4td3.common.precision.Bfloat16Copy` copies (output layers float32), refreshed by
        :meth:`refresh_target_copies` after each soft update instead of cast on every pass."""
        if self.precision == "fp32":
            return self.actor_target, self.critic_target
        copies: tuple[Bfloat16Copy, Bfloat16Copy] | None = getattr(self, "_bf16_targets", None)
        if copies is None or not self._copies_current(*copies):
            actor_out, critic_out = self._output_layers()
            memo: dict = {}  # one copy of a features extractor the targets share
            copies = (
                Bfloat16Copy(self.actor_target, (actor_out,), memo),
                Bfloat16Copy(self.critic_target, (critic_out,), memo),
            )
            self._bf16_targets = copies
        return copies[0].module, copies[1].module

    def _copies_current(self, actor_copy: Bfloat16Copy, critic_copy: Bfloat16Copy) -> bool:
        """Whether the copies are of the current target networks, on their device."""
        same = actor_copy.source is self.actor_target and critic_copy.source is self.critic_target
        device = next(self.actor_target.parameters()).device
        return same and next(actor_copy.module.parameters()).device == device

    def online_shadows(self) -> tuple[Bfloat16Shadows | None, Bfloat16Shadows | None]:
        """The actor's and the critics' :class:`~sb3_d4td3.common.precision.Bfloat16Shadows` for their training
        passes and optimizer steps in ``"bf16"`` (output layers float32); None for both in ``"fp32"`` or with an
        optimizer other than Adam / AdamW, which then train under plain autocast."""
        if self.precision == "fp32":
            return None, None
        networks = ((self.actor, self.actor.optimizer), (self.critic, self.critic.optimizer))
        # built again when a network, an optimizer or the device changed (the shadows hold the old ones: no id reuse)
        key = (*(id(x) for pair in networks for x in pair), next(self.actor.parameters()).device)
        shadows: tuple[Bfloat16Shadows | None, ...] | None = getattr(self, "_bf16_online", None)
        if shadows is None or getattr(self, "_bf16_online_key", None) != key:
            layers = (*MATMUL_LAYERS, BatchedLinear)
            actor_out, critic_out = self._output_layers()
            # both or neither (one optimizer class for both): a network on plain autocast must see its own weights
            actor: Bfloat16Shadows | None
            critic: Bfloat16Shadows | None
            if all(shadow_step_supports(optimizer) for _, optimizer in networks):
                actor = Bfloat16Shadows(self.actor, self.actor.optimizer, (actor_out,), layers)
                # a features extractor shared with the actor trains with the actor (the critics' passes do not
                # differentiate it): its shadows are the actor's
                critic = Bfloat16Shadows(self.critic, self.critic.optimizer, (critic_out,), layers, actor.masters)
            else:
                actor = critic = None
            shadows = (actor, critic)
            self._bf16_online, self._bf16_online_key = shadows, key
        return shadows[0], shadows[1]

    def target_copy_parameters(self) -> tuple[list[th.Tensor] | None, list[th.Tensor] | None]:
        """The parameters of the ``"bf16"`` copies of :meth:`target_networks`, in the order of ``actor_target`` and
        ``critic_target``'s, for a soft update to write in its pass; (None, None) where there are no current copies
        (``"fp32"``, or before the next :meth:`target_networks` builds them from the targets)."""
        copies: tuple[Bfloat16Copy, Bfloat16Copy] | None = getattr(self, "_bf16_targets", None)
        if self.precision == "fp32" or copies is None or not self._copies_current(*copies):
            return None, None
        return copies[0].parameters, copies[1].parameters

    def refresh_target_copies(self, buffers_only: bool = False) -> None:
        """Bring the ``"bf16"`` copies of :meth:`target_networks` up to the targets' weights (no-op in ``"fp32"``).

        :param buffers_only: only their buffers (a soft update wrote the parameters, :meth:`target_copy_parameters`)
        """
        for target_copy in getattr(self, "_bf16_targets", None) or ():
            target_copy.refresh(buffers_only)

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:
        result = super().load_state_dict(*args, **kwargs)
        self.refresh_target_copies()  # the targets may have changed
        for shadows in getattr(self, "_bf16_online", None) or ():
            if shadows is not None:
                shadows.refresh()  # and the online networks
        return result

    @contextlib.contextmanager
    def autocast(self) -> Iterator[None]:
        """The context of this policy's forward passes (for ``precision="bf16"``: bfloat16 autocast, and the float32
        output layers' matmuls in bfloat16 with float32 outputs, :func:`~sb3_d4td3.common.precision.float32_matmuls`)."""
        device = self.device  # SB3's property walks the parameters: once, not twice
        with autocast(self.precision, device), float32_matmuls(self.precision, device):
            yield

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        with self.autocast():
            return self.actor(observation).float()

    def obs_to_tensor(self, observation: np.ndarray | Mapping[str, Any]) -> tuple[PyTorchObs, bool]:
        """SB3's conversion; a nested dict observation (of an env that D4TD3 wrapped in ``FlattenNestedDict``) is
        flattened first, so that ``predict`` takes the raw env's observations."""
        if isinstance(observation, Mapping) and any(isinstance(value, Mapping) for value in observation.values()):
            observation = flatten_dict_obs(observation)
        return super().obs_to_tensor(observation)  # type: ignore[arg-type]


MlpPolicy = D4TD3Policy


class CnnPolicy(D4TD3Policy):
    """:class:`D4TD3Policy` for image observations: SB3's ``NatureCNN`` features extractor by default (as TD3's
    ``CnnPolicy``); every other argument as :class:`D4TD3Policy`.

    :param observation_space: observation space
    :param action_space: action space
    :param lr_schedule: learning rate schedule
    :param features_extractor_class: features extractor class
    :param kwargs: :class:`D4TD3Policy`'s other arguments, by keyword
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        **kwargs: Any,
    ):
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )


class MultiInputPolicy(D4TD3Policy):
    """:class:`D4TD3Policy` for ``Dict`` observations: SB3's ``CombinedExtractor`` by default (as TD3's
    ``MultiInputPolicy``); every other argument as :class:`D4TD3Policy`.

    :param observation_space: observation space
    :param action_space: action space
    :param lr_schedule: learning rate schedule
    :param features_extractor_class: features extractor class
    :param kwargs: :class:`D4TD3Policy`'s other arguments, by keyword
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ):
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )
