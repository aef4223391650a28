"""The critics of D4TD3 and D4PG: an ensemble of quantile critics evaluated together.

Each layer keeps its weights as one (n_critics, in, out) tensor and runs as a single batched matmul
(``torch.baddbmm``), so two critics cost one kernel call per layer, not one per critic.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class BatchedLinear(nn.Module):
    """``n_members`` independent linear layers y_k = x_k W_k + b_k, stored as weight (K, in, out), bias (K, 1, out).

    Initialised like :class:`torch.nn.Linear` (uniform in +-1/sqrt(in) for weights and biases).

    :param n_members: number of independent layers K
    :param in_features: input size
    :param out_features: output size
    :param fan_in: fan-in used for the initialisation bound (default ``in_features``)
    :param bias: whether the layers have biases
    """

    def __init__(self, n_members: int, in_features: int, out_features: int, fan_in: int | None = None, bias: bool = True):
        super().__init__()
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        bound = 1.0 / math.sqrt(fan_in or in_features) if (fan_in or in_features) > 0 else 0.0
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features).uniform_(-bound, bound))
        if bias:
            self.bias = nn.Parameter(th.empty(n_members, 1, out_features).uniform_(-bound, bound))
        else:
            self.register_parameter("bias", None)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """:param x: inputs, shape (K, batch, in); returns (K, batch, out)."""
        return th.bmm(x, self.weight) if self.bias is None else th.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class QuantileCriticEnsemble(BaseModel):
    """``n_critics`` critics Z_k(s, a), each an MLP from (features, action) to ``n_quantiles`` values.

    The first layer is split into a features part and an action part, [x, a] W = x W_x + a W_a (``layers[0]`` holds
    W_x and the bias, ``action_layer`` W_a): the same result as concatenating, without the copy, and the actor's
    gradient dQ/da never touches W_x. As in SB3's ``ContinuousCritic``, ``parameters()`` lists the features
    extractor's first (SB3's tests pair the actor's and critic's extractor parameters by position).

    :param observation_space: observation space
    :param action_space: action space
    :param net_arch: hidden layer sizes of every critic
    :param features_extractor: network extracting features from observations
    :param features_dim: number of features
    :param activation_fn: activation function
    :param normalize_images: whether to divide images by 255
    :param n_critics: number of critics K
    :param n_quantiles: number of quantiles N per critic (1 for a plain Q-value critic)
    :param share_features_extractor: whether the features extractor is shared with the actor (then it gets no
        gradient from the critic loss)
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        n_quantiles: int = 101,
        share_features_extractor: bool = False,
    ):
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.features_dim = features_dim
        self.n_critics, self.n_quantiles = n_critics, n_quantiles
        self.share_features_extractor = share_features_extractor
        action_dim = get_action_dim(self.action_space)
        sizes = [features_dim, *net_arch, n_quantiles]
        first = BatchedLinear(n_critics, features_dim, sizes[1], fan_in=features_dim + action_dim)
        self.layers = nn.ModuleList([first] + [BatchedLinear(n_critics, i, o) for i, o in itertools.pairwise(sizes[1:])])
        # a submodule, not a parameter of this module: those would come before the features extractor's
        self.action_layer = BatchedLinear(n_critics, action_dim, sizes[1], fan_in=features_dim + action_dim, bias=False)
        self.activation = activation_fn()
        self._relu = activation_fn is nn.ReLU  # applied in place

    @property
    def action_weight(self) -> nn.Parameter:
        """W_a, the action part of the first layer, shape (n_critics, action_dim, first hidden size)."""
        return self.action_layer.weight

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        if prefix + "action_weight" in state_dict:  # saved before W_a moved into action_layer
            state_dict[prefix + "action_layer.weight"] = state_dict.pop(prefix + "action_weight")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, obs: th.Tensor, actions: th.Tensor, n_members: int | None = None) -> th.Tensor:
        """Quantiles of the first ``n_members`` critics (all by default), shape (batch, n_members, n_quantiles)."""
        return self._run(obs, actions, n_members or self.n_critics, mean_only=False).transpose(0, 1)

    def q_values(self, obs: th.Tensor, actions: th.Tensor, n_members: int | None = None) -> th.Tensor:
        """Q_k(s, a) = mean_i Z_k,i(s, a) of the first ``n_members`` critics, shape (batch, n_members).

        The mean of a linear layer's outputs is the layer with averaged weights: one output instead of N.
        """
        return self._run(obs, actions, n_members or self.n_critics, mean_only=True)[..., 0].transpose(0, 1)

    def _run(self, obs: th.Tensor, actions: th.Tensor, k: int, mean_only: bool) -> th.Tensor:
        """Outputs of the first k critics, shape (k, batch, n_quantiles), or (k, batch, 1) for their means."""
        with th.set_grad_enabled(th.is_grad_enabled() and not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        last = len(self.layers) - 1

        def params(index: int, weight: th.Tensor, bias: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            if k < self.n_critics:  # slicing only when needed: a slice's backward allocates a full-size gradient
                weight, bias = weight[:k], bias[:k]
            if mean_only and index == last:
                weight, bias = weight.mean(dim=2, keepdim=True), bias.mean(dim=2, keepdim=True)
            return weight, bias

        layers = cast(list[BatchedLinear], list(self.layers))
        weight, bias = params(0, layers[0].weight, layers[0].bias)
        action_weight, _ = params(0, self.action_layer.weight, layers[0].bias)
        # h_1 = x W_x + a W_a + b_1 for every critic (in place where autograd allows: baddbmm's backward needs its
        # operands, not its result; under autocast an in-place op would mix bfloat16 and float32 operands)
        if th.is_autocast_enabled(features.device.type):
            # inputs without gradient: cast once, then expand (autocast would cast the k copies); with one, autocast
            # casts after the expand, so that the k critics' gradients add up in float32
            dtype = th.get_autocast_dtype(features.device.type)
            features = features if features.requires_grad else features.to(dtype)
            actions = actions if actions.requires_grad else actions.to(dtype)
        h = th.baddbmm(bias, features.expand(k, -1, -1), weight)
        if th.is_autocast_enabled(h.device.type) and not h.dtype == actions.dtype == action_weight.dtype:
            h = th.baddbmm(h, actions.expand(k, -1, -1), action_weight)
        else:  # bfloat16 shadows and cast actions under autocast: one dtype, in place too
            h = h.baddbmm_(actions.expand(k, -1, -1), action_weight)
        for index in range(1, last + 1):
            h = th.relu_(h) if self._relu else self.activation(h)
            weight, bias = params(index, layers[index].weight, layers[index].bias)
            if index == last and th.is_autocast_enabled(h.device.type):
                # the output layer in float32: a bfloat16 output keeps 8 significant bits, so a return of ~300 would
                # be rounded to steps of 2, the size of a reward (about 2 % of the critic's matmul FLOPs; on the CPU
                # multiplied in bfloat16 with float32 sums, see precision.float32_matmuls)
                with th.autocast(h.device.type, enabled=False):
                    return th.baddbmm(bias, h.float(), weight)
            h = th.baddbmm(bias, h, weight)
        return h
