"""Environments shipped with sb3-d4td3."""

#: Registered episode limit of ``L2MWalkAround-v0`` (difficulty 3's; difficulties 0-2 end at 1000 by themselves).
L2M_MAX_EPISODE_STEPS = 2500


def register_envs() -> None:
    """Register ``L2MWalkAround-v0`` with Gymnasium (idempotent; imports only gymnasium).

    ``TimeLimit`` truncates at ``max_episode_steps`` (2500 unless ``gym.make`` overrides it); the outer
    ``TimeLimitSync`` tells the env that limit, for the reward it pays at the time limit.
    """
    from gymnasium.envs.registration import WrapperSpec, register, registry

    if "L2MWalkAround-v0" not in registry:
        register(
            id="L2MWalkAround-v0",
            entry_point="sb3_d4td3.envs.l2m.env:L2MWalkAroundEnv",
            max_episode_steps=L2M_MAX_EPISODE_STEPS,
            additional_wrappers=(
                WrapperSpec(
                    "L2MTimeLimitSync",
                    "sb3_d4td3.envs.l2m.wrappers:TimeLimitSync",
                    {"registered_limit": L2M_MAX_EPISODE_STEPS},
                ),
            ),
        )
