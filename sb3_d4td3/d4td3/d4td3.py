"""D4TD3: TD3 with D4PG's distributional critic, n-step returns and prioritized replay (one code path for all)."""

from __future__ import annotations

import io
import pathlib
import warnings
from collections.abc import Iterable
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.td3 import TD3

from sb3_d4td3.common.buffers import NStepPrioritizedReplayBuffer
from sb3_d4td3.common.dict_buffers import DictNStepPrioritizedReplayBuffer, DictNStepReplayBuffer
from sb3_d4td3.common.losses import quantile_huber_loss, quantile_midpoints, reduce_twin_quantiles
from sb3_d4td3.common.nested_dict import FlattenNestedDict, is_nested_dict
from sb3_d4td3.common.precision import (
    Bfloat16Shadows,
    float32_matmuls,
    native_bf16,
    optimizer_step,
    resolve_precision,
    swapped,
)
from sb3_d4td3.common.safe_io import atomic_save
from sb3_d4td3.common.soft_update import soft_update
from sb3_d4td3.d4td3.checks import validate_arguments
from sb3_d4td3.d4td3.critics import QuantileCriticEnsemble
from sb3_d4td3.d4td3.policies import CnnPolicy, D4TD3Policy, MlpPolicy, MultiInputPolicy

N_STEP_BUFFERS = (NStepReplayBuffer, DictNStepReplayBuffer)  # buffers that take n_steps and gamma

SelfD4TD3 = TypeVar("SelfD4TD3", bound="D4TD3")


class _Networks(NamedTuple):
    """What a gradient step runs: the target networks' forward copies, and the online networks' bfloat16 shadows
    (None in ``"fp32"``)."""

    actor_target: th.nn.Module
    critic_target: th.nn.Module
    actor_shadows: Bfloat16Shadows | None
    critic_shadows: Bfloat16Shadows | None


class D4TD3(TD3):
    """D4TD3 (Learn to Move 2019, 4th place): TD3 with D4PG's distributional critics, n-step returns and
    prioritized replay.

    Paper: N. Bach, A. Melnik, M. Schilling, T. Korthals, H. Ritter, "Learn to Move Through a Combination of Policy
    Gradient Algorithms: DDPG, D4PG, and TD3", LOD 2020, LNCS 12566 (https://doi.org/10.1007/978-3-030-64580-9_52).
    Built on TD3 (Fujimoto et al. 2018, https://arxiv.org/abs/1802.09477) and D4PG (Barth-Maron et al. 2018,
    https://arxiv.org/abs/1804.08617), with quantile critics (Dabney et al. 2018, https://arxiv.org/abs/1710.10044).

    Every component of the paper's Table 1 is a switch:

    ============================  ==========================================  ==========================
    component                     D4TD3 (default)                             off
    ============================  ==========================================  ==========================
    distributional critic         ``distributional=True, n_quantiles=101``    ``distributional=False``
    n-step returns                ``n_steps=5``                               ``n_steps=1``
    prioritized replay            ``prioritized_replay=True``                 ``prioritized_replay=False``
    twin critics (clipped dbl Q)  ``n_critics=2``                             ``n_critics=1``
    delayed policy updates        ``policy_delay=2``                          ``policy_delay=1``
    target policy smoothing       ``target_policy_noise=0.2``                 ``target_policy_noise=0``
    ============================  ==========================================  ==========================

    :class:`~sb3_d4td3.D4PG` is this class with the last three off; TD3 is the first three off.

    :param policy: policy class or alias: ``"MlpPolicy"``, ``"CnnPolicy"`` (images) or ``"MultiInputPolicy"``
        (``Dict`` observations)
    :param env: environment (or its Gymnasium id); an env with a nested ``Dict`` observation space is wrapped in
        :class:`~sb3_d4td3.common.nested_dict.FlattenNestedDict` (SB3 refuses nested spaces)
    :param learning_rate: Adam learning rate of actor and critics, or a schedule of the progress remaining
    :param buffer_size: replay buffer capacity (may be smaller than ``batch_size``: batches are drawn with replacement)
    :param learning_starts: environment steps collected before learning starts
    :param batch_size: minibatch size of every gradient step
    :param tau: Polyak coefficient of the target updates, in [0, 1] (0: the targets stay as initialised)
    :param gamma: discount factor
    :param train_freq: train every ``train_freq`` steps, or ``(n, "step" | "episode")``
    :param gradient_steps: gradient steps after each rollout; -1: as many as environment steps collected
    :param action_noise: exploration noise; ``None`` uses Gaussian noise of std ``exploration_noise``
    :param replay_buffer_class: replay buffer class; ``None`` picks one from ``prioritized_replay``, ``n_steps``
        and the observation space (``Dict`` spaces get the ``Dict`` variants of the same buffers).
        An :class:`~stable_baselines3.common.buffers.NStepReplayBuffer` or
        :class:`~sb3_d4td3.common.dict_buffers.DictNStepReplayBuffer` subclass gets ``n_steps`` and ``gamma``
        unless ``replay_buffer_kwargs`` sets them (those then win and ``n_steps`` follows them)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer (``alpha``, ``beta0`` for prioritized replay)
    :param optimize_memory_usage: SB3's memory-saving buffer layout (needs
        ``replay_buffer_kwargs=dict(handle_timeout_termination=False)`` as in SB3; flat observations only; with
        ``prioritized_replay=False`` only for ``n_steps=1``, as SB3's ``NStepReplayBuffer`` does not support it)
    :param n_steps: n of the n-step returns (>= 1); the buffer gives the n-step reward sums and their discounts
    :param policy_delay: critic updates per actor (and target) update, >= 1
    :param target_policy_noise: std of the Gaussian noise added to the target action (>= 0; 0: no smoothing)
    :param target_noise_clip: limit of the absolute value of that noise (>= 0)
    :param n_critics: number of critics (>= 1); ``policy_kwargs["n_critics"]`` takes precedence, as in TQC
    :param n_quantiles: quantiles per critic (>= 1); default 101, or 1 when ``distributional=False``;
        ``policy_kwargs["n_quantiles"]`` takes precedence
    :param distributional: quantile critics trained with the quantile Huber loss (``True``) or scalar critics
        trained with the squared TD error, as TD3 (``False``, needs ``n_quantiles=1``)
    :param twin_reduction: how the target critics' quantiles combine into the target distribution, one of
        ``"lower_mean"`` (per sample the critic with the lower mean: the paper's clipped double Q),
        ``"quantile_min"`` (element-wise minimum of the sorted quantiles) or ``"truncate"`` (TQC: pool, sort and
        drop the top ``top_quantiles_to_drop_per_net`` per critic)
    :param top_quantiles_to_drop_per_net: quantiles dropped per critic by ``twin_reduction="truncate"``
    :param actor_critic: critic the actor maximises: ``"lower_mean"`` (per sample the critic with the lower mean
        at (s, pi(s))) or ``"first"`` (critic 1, as TD3)
    :param prioritized_replay: with ``replay_buffer_class=None``, use the
        :class:`~sb3_d4td3.NStepPrioritizedReplayBuffer` (``True``) or SB3's uniform (n-step) buffer (``False``)
    :param exploration_noise: std of the default Gaussian exploration noise, in the action space scaled to [-1, 1]
        (>= 0; 0 turns it off); used only when ``action_noise`` is ``None``
    :param priority_epsilon: added to ``|TD error|`` so that no priority is zero (> 0)
    :param precision: compute precision of the actor's and critics' forward and backward passes: ``"fp32"``,
        ``"bf16"`` (bfloat16 autocast; master weights, Adam state, target networks, targets, the loss's
        accumulation, importance weights and priorities stay float32, and the output layers, whose matmuls
        multiply in bfloat16, sum and return float32) or ``"auto"`` (``"bf16"`` on a device with native bfloat16
        matmuls, else ``"fp32"``; chosen again wherever the model is loaded; ``policy.precision`` says which).
        ``D4TD3.load(path, precision=...)`` loads a model saved in one precision to run in another. ``"bf16"``
        warns on a device without native bfloat16 matmuls (a CPU without AMX-BF16 or AVX512-BF16), where it runs
        10-20x slower than ``"fp32"``
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: tensorboard log folder (``None``: no tensorboard)
    :param policy_kwargs: keyword arguments of the policy (``net_arch``, ``n_critics``, ``n_quantiles``, ...); kept
        as given (``n_critics`` and ``n_quantiles`` are added only when the policy is built), so that ``load`` with
        the same ``policy_kwargs`` matches them, as with TD3
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device (``"auto"``: GPU if available)
    :param _init_setup_model: build the networks and buffer now
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: D4TD3Policy
    critic: QuantileCriticEnsemble  # type: ignore[assignment]  # TD3's are ContinuousCritic
    critic_target: QuantileCriticEnsemble  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[D4TD3Policy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 5,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        n_critics: int = 2,
        n_quantiles: int | None = None,
        distributional: bool = True,
        twin_reduction: str = "lower_mean",
        top_quantiles_to_drop_per_net: int = 2,
        actor_critic: str = "lower_mean",
        prioritized_replay: bool = True,
        exploration_noise: float = 0.1,
        priority_epsilon: float = 1e-6,
        precision: str = "fp32",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        policy_kwargs = dict(policy_kwargs or {})
        n_critics = policy_kwargs.get("n_critics", n_critics)
        n_quantiles = policy_kwargs.get("n_quantiles", n_quantiles)
        n_quantiles = (101 if distributional else 1) if n_quantiles is None else n_quantiles
        validate_arguments(locals())
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.n_critics, self.n_quantiles, self.distributional = n_critics, n_quantiles, distributional
        self.twin_reduction, self.top_quantiles_to_drop_per_net = twin_reduction, top_quantiles_to_drop_per_net
        self.actor_critic, self.prioritized_replay = actor_critic, prioritized_replay
        self.exploration_noise, self.priority_epsilon, self.precision = exploration_noise, priority_epsilon, precision
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if self.precision == "bf16" and not native_bf16(self.device):
            warnings.warn(
                f'precision="bf16" on {self.device}, which has no native bfloat16 matmuls (AMX or AVX512-BF16 on a '
                'CPU): they are emulated, 10-20x slower than float32; precision="fp32" or "auto" avoids it',
                stacklevel=2,
            )
        ours = self._configure_replay_buffer()
        policy_kwargs = self.policy_kwargs  # as given: what save() stores and load(policy_kwargs=...) compares
        precision = resolve_precision(self.precision, self.device)  # "auto": for this device (saved as "auto")
        built_with = {"n_critics": self.n_critics, "n_quantiles": self.n_quantiles, "precision": precision}
        self.policy_kwargs = {**built_with, **policy_kwargs}
        try:
            with warnings.catch_warnings():
                if ours:  # n_steps and gamma are in replay_buffer_kwargs: SB3's "n_steps is ignored" does not apply
                    warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom")
                super()._setup_model()
        finally:
            self.policy_kwargs = policy_kwargs
        if self.action_noise is None and self.exploration_noise > 0:
            n_actions = get_action_dim(self.action_space)
            self.action_noise = NormalActionNoise(np.zeros(n_actions), np.full(n_actions, self.exploration_noise))
        self._taus = quantile_midpoints(self.n_quantiles, self.device)
        self._actor_params = list(self.actor.parameters())

    def _configure_replay_buffer(self) -> bool:
        """Pick the buffer class and pass it n_steps and gamma; True when the buffer computes n-step returns."""
        if self.replay_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            if self.prioritized_replay:
                self.replay_buffer_class = DictNStepPrioritizedReplayBuffer if dict_obs else NStepPrioritizedReplayBuffer
            elif self.n_steps > 1:
                self.replay_buffer_class = DictNStepReplayBuffer if dict_obs else NStepReplayBuffer
            else:
                self.replay_buffer_class = DictReplayBuffer if dict_obs else ReplayBuffer
        if not issubclass(self.replay_buffer_class, N_STEP_BUFFERS):
            return False
        self.replay_buffer_kwargs = dict(self.replay_buffer_kwargs)
        self.n_steps = self.replay_buffer_kwargs.setdefault("n_steps", self.n_steps)
        self.replay_buffer_kwargs.setdefault("gamma", self.gamma)
        return True

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping; before it, an env with a nested ``Dict`` observation space gets ``FlattenNestedDict``."""
        # getattr: what is not an env (say, an id passed to ``load``) gets SB3's own ValueError below
        if not isinstance(env, VecEnv) and is_nested_dict(getattr(env, "observation_space", None)):
            if verbose >= 1:
                print("Wrapping the env in a FlattenNestedDict (SB3 does not support nested Dict spaces).")
            env = FlattenNestedDict(env)
        return TD3._wrap_env(env, verbose, monitor_wrapper)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        update_beta = getattr(self.replay_buffer, "update_beta", None)
        if update_beta is not None:
            update_beta(1.0 - self._current_progress_remaining)
        # bf16: target copies with bfloat16 weights, and the online networks' bfloat16 shadows (their Adam steps
        # update them)
        networks = _Networks(*self.policy.target_networks(), *self.policy.online_shadows())
        logs: dict[str, list] = {"actor_loss": [], "critic_loss": [], "priority_mean": []}
        # bf16: the float32 output layers' matmuls, backward passes included, in bfloat16 with float32 outputs
        with float32_matmuls(self.policy.precision, self.device):
            for _ in range(gradient_steps):
                self._gradient_step(batch_size, networks, logs)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key in ("actor_loss", "critic_loss"):
            if logs[key]:
                self.logger.record(f"train/{key}", th.stack(logs[key]).mean().item())
        if logs["priority_mean"]:
            self.logger.record("train/priority_mean", float(np.mean(logs["priority_mean"])))
        beta = getattr(self.replay_buffer, "beta", None)
        if beta is not None:
            self.logger.record("train/beta", float(beta))

    def _gradient_step(self, batch_size: int, networks: _Networks, logs: dict[str, list]) -> None:
        """One update: the critics on a sampled batch, its priorities, and on every ``policy_delay``-th update the
        actor and the targets. Losses and the mean priority go into ``logs``."""
        self._n_updates += 1
        data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
        weights = getattr(data, "weights", None)
        target = self._target_quantiles(data, networks)
        with self.policy.autocast(), swapped(networks.critic_shadows):
            current = self.critic(data.observations, data.actions).float()  # (batch, n_critics, n_quantiles)
        if self.distributional:
            # per sample: sum_k mean_ij rho_tau_i(Y_j - theta_ki)
            per_sample = quantile_huber_loss(current, target, self._taus)
        else:
            # per sample: sum_k (Q_k - Y)^2
            per_sample = (current - target[:, None, :]).pow(2).sum(dim=(1, 2))
        # importance-sampling weights w_i correct the prioritized sampling: L = mean_i w_i l_i
        critic_loss = (per_sample * weights.view(-1)).mean() if weights is not None else per_sample.mean()
        logs["critic_loss"].append(critic_loss.detach())
        optimizer_step(self.critic.optimizer, critic_loss, networks.critic_shadows)

        update_priorities = getattr(self.replay_buffer, "update_priorities", None)
        if update_priorities is not None:
            with th.no_grad():
                # p_i = mean_k |mean_j Y_j - mean_i theta_ki| + epsilon
                td_error = (target.mean(dim=1, keepdim=True) - current.mean(dim=2)).abs().mean(dim=1)
                priorities = (td_error + self.priority_epsilon).cpu().numpy()
            update_priorities(getattr(data, "indices", None), priorities)
            logs["priority_mean"].append(priorities.mean())

        if self._n_updates % self.policy_delay == 0:
            # maximise Q(s, pi(s)) = mean_i theta_ki(s, pi(s)) of the lower-mean critic (or of critic 1); a new
            # autocast region: the critics' bfloat16 weights are those after their optimizer step
            actor_members = 1 if self.actor_critic == "first" else None
            with self.policy.autocast(), swapped(networks.actor_shadows), swapped(networks.critic_shadows):
                q_values = self.critic.q_values(data.observations, self.actor(data.observations), actor_members)
            actor_loss = -q_values.float().min(dim=1).values.mean()
            logs["actor_loss"].append(actor_loss.detach())
            # the critics get no gradient from this loss
            optimizer_step(self.actor.optimizer, actor_loss, networks.actor_shadows, inputs=self._actor_params)
            self._update_targets()

    @th.no_grad()
    def _target_quantiles(self, data: Any, networks: _Networks) -> th.Tensor:
        """Y = R + (1 - done) gamma^k Z(s', a'), shape (batch, M): the target critics' quantiles at the smoothed
        target action, reduced over critics (clipped double Q on distributions)."""
        # n-step buffers give gamma^k of the k steps actually summed; plain buffers leave it to gamma
        discounts = data.discounts if data.discounts is not None else self.gamma
        # a' = clip(pi'(s') + clip(eps, -c, c), -1, 1), eps ~ N(0, sigma^2)
        with self.policy.autocast():
            next_actions = networks.actor_target(data.next_observations).float()
        if self.target_policy_noise > 0:
            noise = th.randn_like(next_actions).mul_(self.target_policy_noise)
            noise = noise.clamp_(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (next_actions + noise).clamp_(-1, 1)
        with self.policy.autocast():
            next_quantiles = networks.critic_target(data.next_observations, next_actions).float()
        next_quantiles = reduce_twin_quantiles(next_quantiles, self.twin_reduction, self.top_quantiles_to_drop_per_net)
        return data.rewards + (1 - data.dones) * discounts * next_quantiles

    def _update_targets(self) -> None:
        """theta' <- tau theta + (1 - tau) theta' for actor and critics (SB3's ``polyak_update``, bit for bit; in
        ``"bf16"`` each target's bfloat16 copy written in the same pass); batch-norm statistics copied."""
        actor_copies, critic_copies = self.policy.target_copy_parameters()
        soft_update(self.critic.parameters(), self.critic_target.parameters(), self.tau, critic_copies)
        soft_update(self.actor.parameters(), self.actor_target.parameters(), self.tau, actor_copies)
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self.policy.refresh_target_copies(buffers_only=True)

    def learn(
        self: SelfD4TD3,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "D4TD3",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfD4TD3:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def learn_async(self: SelfD4TD3, total_timesteps: int, **kwargs: Any) -> SelfD4TD3:
        """The paper's asynchronous samplers (own actor copies, weights synced every ``weight_sync_interval``
        updates): see :func:`sb3_d4td3.distributed.learn_async` for the arguments."""
        from sb3_d4td3.distributed import learn_async

        return learn_async(self, total_timesteps, **kwargs)

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model as SB3 does, atomically: into a temporary file in the same folder, then renamed."""
        atomic_save(path, "zip", lambda target: super(D4TD3, self).save(target, exclude, include))

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Pickle the replay buffer (priorities included), atomically as :meth:`save`."""
        atomic_save(path, "pkl", lambda target: super(D4TD3, self).save_replay_buffer(target))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_taus", "_actor_params"]
