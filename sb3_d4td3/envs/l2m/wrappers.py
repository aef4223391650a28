"""Wrapper that keeps the L2M env's own time limit equal to ``gym.make``'s ``max_episode_steps``.

Gymnasium's ``TimeLimit`` truncates outside the env, which then cannot know the limit; the env needs it
for the reward paid at the time limit. Registration applies this wrapper around ``TimeLimit``.
"""

from __future__ import annotations

import gymnasium as gym


class TimeLimitSync(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Registered outside ``TimeLimit``: sets the env's ``time_limit`` to ``gym.make``'s ``max_episode_steps``.

    The registered default (``registered_limit``) never lengthens a difficulty's own limit, so
    ``gym.make("L2MWalkAround-v0", difficulty=2)`` ends at 1000 steps and ``max_episode_steps=1000``
    pays the time-limit reward at step 1000.

    :param env: the ``TimeLimit``-wrapped env
    :param registered_limit: the registration's ``max_episode_steps``
    """

    def __init__(self, env: gym.Env, registered_limit: int | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, registered_limit=registered_limit)
        gym.Wrapper.__init__(self, env)
        limit = env.spec.max_episode_steps if env.spec is not None else None
        base = env.unwrapped
        if limit is None or not hasattr(base, "time_limit"):
            return
        if limit == registered_limit:
            base.time_limit = min(base.time_limit, limit)
        else:
            base.time_limit = limit
