"""D4TD3: TD3 with distributional critics, n-step returns and prioritized replay."""

from sb3_d4td3.d4td3.d4td3 import D4TD3
from sb3_d4td3.d4td3.policies import D4TD3Policy, MlpPolicy

__all__ = ["D4TD3", "D4TD3Policy", "MlpPolicy"]
