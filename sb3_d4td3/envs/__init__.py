"""Environments shipped with sb3-d4td3."""


def register_envs() -> None:
    """Register ``L2MWalkAround-v0`` with Gymnasium (idempotent; imports only gymnasium)."""
    from gymnasium.envs.registration import register, registry

    if "L2MWalkAround-v0" not in registry:
        register(id="L2MWalkAround-v0", entry_point="sb3_d4td3.envs.l2m.env:L2MWalkAroundEnv", max_episode_steps=2500)
