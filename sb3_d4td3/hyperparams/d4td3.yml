# D4TD3 hyperparameters for the RL Zoo, installed with the package (sb3_d4td3/hyperparams/) and read by default:
#   rl_zoo3 train --algo d4td3 --env L2MWalkAround-v0
# (L2M runs default to --vec-env subproc: one SafeSubprocVecEnv worker per env; --conf-file and --vec-env override.)
# The replay buffer is D4TD3's default (sb3_d4td3.common.buffers.NStepPrioritizedReplayBuffer, chosen by
# `prioritized_replay: True`); the zoo eval()s replay_buffer_kwargs, so it is written as a dict(...) string.
# exploration_noise is the std of D4TD3's Gaussian action noise, in the action space scaled to [-1, 1].

# The paper's configuration (Learn to Move 2019).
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
  policy_kwargs: "dict(net_arch=[512, 512, 256])"   # actor and both critics
  n_quantiles: 101
  n_critics: 2
  twin_reduction: 'lower_mean'
  n_steps: 5
  prioritized_replay: True
  replay_buffer_kwargs: "dict(alpha=0.6, beta0=0.4)"
  buffer_size: 1000000
  batch_size: 256
  # bf16 passes (float32 masters, Adam state, targets and loss) where the CPU has AMX or AVX512-BF16 (or the GPU
  # bf16): half the CPU time per update of fp32, at parity with it (benchmarks/results/learning_l2m2d_bf16.md);
  # fp32 elsewhere, where emulated bf16 runs 10-20x slower. -params precision:"'fp32'" (or 'bf16') pins one
  precision: 'auto'
  learning_rate: !!float 1e-4
  gamma: 0.99
  tau: 0.005
  exploration_noise: 0.2         # Gaussian; 0.1 in muscle-excitation units ([0, 1] actions)
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  # Experiment 1: a noise-free test episode every 500 updates, to logs/d4td3/L2MWalkAround-v0_<id>/test_episodes.csv
  callback:
    - sb3_d4td3.experiments.TestEpisodeCallback:
        every_updates: 500

# Learns quickly: with seed 0, evaluation reward -198 after 4k steps, -100 to -170 from 6k to 10k.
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
