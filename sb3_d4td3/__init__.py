"""D4TD3 and D4PG for Stable-Baselines3, and the Learn to Move walker on MuJoCo."""

from sb3_d4td3.version import __version__

__all__ = ["__version__"]
