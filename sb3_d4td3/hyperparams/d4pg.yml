# D4PG hyperparameters for the RL Zoo, installed with the package (sb3_d4td3/hyperparams/) and read by default:
#   rl_zoo3 train --algo d4pg --env L2MWalkAround-v0
# (L2M runs default to --vec-env subproc: one SafeSubprocVecEnv worker per env; --conf-file and --vec-env override.)
# The replay buffer is D4PG's default (sb3_d4td3.common.buffers.NStepPrioritizedReplayBuffer, chosen by
# `prioritized_replay: True`); the zoo eval()s replay_buffer_kwargs, so it is written as a dict(...) string.
# exploration_noise is the std of D4PG's Gaussian action noise, in the action space scaled to [-1, 1].

# The paper's configuration (Learn to Move 2019) for its D4PG runs.
L2MWalkAround-v0:
  n_envs: 22                     # 22 samplers, each in its own process (the default vec env on L2M)
  env_kwargs:
    max_episode_steps: 1000      # training episodes cut at 1000 steps (the env's own limit is 2500)
  # gradient updates = (n_timesteps - learning_starts) / n_envs * gradient_steps
  #                  = (2_211_000 - 11_000) / 22 * 10 = 1_000_000
  n_timesteps: 2211000
  learning_starts: 11000
  train_freq: 1
  gradient_steps: 10
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[512, 512, 256])"   # actor and critic
  n_quantiles: 101
  n_critics: 1                   # D4PG: one critic, no policy delay, no target policy smoothing
  n_steps: 5
  prioritized_replay: True
  replay_buffer_kwargs: "dict(alpha=0.6, beta0=0.4)"
  buffer_size: 1000000
  batch_size: 256
  # fp32, not D4TD3's 'auto': D4PG's bf16 parity is not established at these defaults (5-step returns, 101
  # quantiles: on Pendulum bf16 missed in 8000 steps on more seeds than fp32, though it learned in twice the steps;
  # benchmarks/results/bf16_parity.md). -params precision:"'auto'" (or 'bf16') for bf16 where it is native
  precision: 'fp32'
  learning_rate: !!float 1e-4
  gamma: 0.99
  tau: 0.005
  exploration_noise: 0.2         # Gaussian; 0.1 in muscle-excitation units ([0, 1] actions)
  policy_delay: 1
  target_policy_noise: 0.0
  # Experiment 1: a noise-free test episode every 500 updates, to logs/d4pg/L2MWalkAround-v0_<id>/test_episodes.csv
  callback:
    - sb3_d4td3.experiments.TestEpisodeCallback:
        every_updates: 500

# Learns within about 10k steps (the D4TD3 entry, same settings: -198 after 4k steps with seed 0).
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256, 256])"
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 1e-3
  train_freq: 1
  gradient_steps: 1
  n_quantiles: 25
  n_steps: 3
  replay_buffer_kwargs: "dict(alpha=0.6, beta0=0.4)"
  exploration_noise: 0.1

# MuJoCo v5 locomotion (TD3's zoo settings, with 3-step returns and 25 quantiles per critic).
HalfCheetah-v5: &mujoco-defaults
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256, 256])"
  learning_starts: 10000
  buffer_size: 1000000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  n_quantiles: 25
  n_steps: 3
  replay_buffer_kwargs: "dict(alpha=0.6, beta0=0.4)"
  exploration_noise: 0.1

Hopper-v5:
  <<: *mujoco-defaults

Walker2d-v5:
  <<: *mujoco-defaults
