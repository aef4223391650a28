"""Asynchronous samplers for D4TD3 and D4PG: Ray actors or local processes feeding one learner.

Ray is optional (``pip install sb3-d4td3[ray]``) and imported only when ``backend="ray"`` is used.
"""

from sb3_d4td3.distributed.api import learn_async
from sb3_d4td3.distributed.learner import AsyncStats, AsyncTrainer
from sb3_d4td3.distributed.local_pool import LocalSamplerPool
from sb3_d4td3.distributed.pools import SamplerError
from sb3_d4td3.distributed.ray_pool import RaySamplerPool

__all__ = ["AsyncStats", "AsyncTrainer", "LocalSamplerPool", "RaySamplerPool", "SamplerError", "learn_async"]
