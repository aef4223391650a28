"""Argument checks of D4TD3's constructor: a ValueError that names the argument and its allowed values."""

from __future__ import annotations

import numbers
from typing import Any

from sb3_d4td3.common.checks import check_int
from sb3_d4td3.common.losses import TWIN_REDUCTIONS, check_quantiles_to_drop
from sb3_d4td3.common.precision import MODEL_PRECISIONS, check_precision

ACTOR_CRITICS = ("lower_mean", "first")


def check_critic_sizes(n_critics: Any, n_quantiles: Any) -> tuple[int, int]:
    """``(n_critics, n_quantiles)`` if both are integers >= 1 (checked by D4TD3 and by its policy, which can be built
    alone); else a ValueError naming the first that is not."""
    n_quantiles = check_int("n_quantiles", n_quantiles, 1)
    return check_int("n_critics", n_critics, 1), n_quantiles


def validate_arguments(args: dict[str, Any]) -> None:
    """Raise a ValueError naming the first constructor argument that is out of range."""
    check_int("n_steps", args["n_steps"], 1)
    check_critic_sizes(args["n_critics"], args["n_quantiles"])
    for name in ("policy_delay", "buffer_size", "batch_size"):
        check_int(name, args[name], 1)
    for name in ("tau", "target_policy_noise", "target_noise_clip", "exploration_noise", "priority_epsilon"):
        if not isinstance(args[name], numbers.Real) or args[name] != args[name]:
            raise ValueError(f"{name} must be a number, got {args[name]!r}")
    checks = [
        # tau = 0 freezes the targets (SB3's batch-norm tests use it), tau = 1 copies the online networks
        ("tau", 0 <= args["tau"] <= 1, "in [0, 1]"),
        ("target_policy_noise", args["target_policy_noise"] >= 0, ">= 0"),
        ("target_noise_clip", args["target_noise_clip"] >= 0, ">= 0"),
        ("exploration_noise", args["exploration_noise"] >= 0, ">= 0"),
        ("priority_epsilon", args["priority_epsilon"] > 0, "> 0"),
        ("twin_reduction", args["twin_reduction"] in TWIN_REDUCTIONS, f"one of {TWIN_REDUCTIONS}"),
        ("actor_critic", args["actor_critic"] in ACTOR_CRITICS, f"one of {ACTOR_CRITICS}"),
        ("n_quantiles", args["distributional"] or args["n_quantiles"] == 1, "1 when distributional=False"),
    ]
    for name, ok, allowed in checks:
        if not ok:
            raise ValueError(f"{name} must be {allowed}, got {args[name]!r}")
    if args["twin_reduction"] == "truncate":
        check_quantiles_to_drop(args["top_quantiles_to_drop_per_net"], args["n_quantiles"])
    check_precision(args["precision"], MODEL_PRECISIONS)
