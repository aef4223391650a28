algo: d4td3
env: L2MWalkAround-v0
env_kwargs:
  dynamics: osim
  model: 2D
seed: 0
trained_in: l2m2d_agent (benchmarks/)
