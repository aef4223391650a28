batch_size: 256
buffer_size: 1000000
exploration_noise: 0.2
gamma: 0.99
gradient_steps: 10
learning_rate: 0.0001
learning_starts: 11000
n_critics: 2
n_envs: 22
n_quantiles: 101
n_steps: 5
n_timesteps: 2211000
policy: MlpPolicy
policy_delay: 2
policy_kwargs: dict(net_arch=[512, 512, 256])
precision: auto
prioritized_replay: true
replay_buffer_kwargs: dict(alpha=0.6, beta0=0.4)
target_noise_clip: 0.5
target_policy_noise: 0.2
tau: 0.005
train_freq: 1
twin_reduction: lower_mean
