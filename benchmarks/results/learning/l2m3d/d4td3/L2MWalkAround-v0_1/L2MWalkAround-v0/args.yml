env_kwargs:
  dynamics: osim
  max_episode_steps: 1000
  model: 3D
