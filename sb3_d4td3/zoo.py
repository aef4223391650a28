"""RL Zoo glue: ``d4td3`` and ``d4pg`` in ``rl_zoo3``'s CLI, their Optuna samplers and the zoo patches.

The RL Zoo has no plugin API and builds its ``--algo`` choices when ``rl_zoo3.utils`` is imported, so the
``sb3_d4td3_hook`` import hook (installed by a ``.pth`` file) calls the functions below right after the zoo's
modules load; the stock commands then know the algorithms with no explicit import::

    rl_zoo3 train --algo d4td3 --env L2MWalkAround-v0 --conf-file hyperparams/d4td3.yml --vec-env subproc
    rl_zoo3 enjoy --algo d4td3 --env L2MWalkAround-v0 -f logs

Where the hook is not installed, ``python -m sb3_d4td3.zoo train|enjoy|record_video ...`` registers
everything, then runs the zoo's command with the remaining arguments. Every function here is idempotent.
"""

from __future__ import annotations

import importlib
import runpy
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import optuna

ALGO_NAMES = {"d4td3": "D4TD3", "d4pg": "D4PG"}  # zoo name -> class exported by sb3_d4td3
NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300], "paper": [512, 512, 256]}
COMMANDS = ("train", "enjoy", "record_video")
_PATCHED = "_sb3_d4td3_patched"


def register_algos() -> None:
    """Add ``d4td3`` and ``d4pg`` to ``rl_zoo3.utils.ALGOS``; test envs with several workers use :mod:`.common.vec_env`."""
    import sb3_d4td3
    from sb3_d4td3.common.vec_env import SafeSubprocVecEnv

    utils = importlib.import_module("rl_zoo3.utils")  # also works while the rl_zoo3 package is still importing
    for name, class_name in ALGO_NAMES.items():
        utils.ALGOS[name] = getattr(sb3_d4td3, class_name)
    utils.SubprocVecEnv = SafeSubprocVecEnv  # create_test_env(n_envs > 1) (enjoy, record_video)


def _suggest(trial: optuna.Trial, td3_parts: bool) -> dict[str, Any]:
    """Draw the raw parameters of one trial (the names are ``trial.params``' keys)."""
    params: dict[str, Any] = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 2e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 6, 9),  # 64 .. 512
        "train_freq": trial.suggest_int("train_freq", 1, 10),
        "tau": trial.suggest_float("tau", 1e-3, 0.08, log=True),
        "noise_std": trial.suggest_float("noise_std", 0.0, 0.5),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCHS)),
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5, 8]),
        "n_quantiles": trial.suggest_categorical("n_quantiles", [25, 51, 101]),
        "alpha": trial.suggest_float("alpha", 0.0, 1.0),
        "beta0": trial.suggest_float("beta0", 0.2, 1.0),
    }
    if td3_parts:
        params["policy_delay"] = trial.suggest_int("policy_delay", 1, 3)
        params["target_policy_noise"] = trial.suggest_float("target_policy_noise", 0.0, 0.5)
        params["twin_reduction"] = trial.suggest_categorical("twin_reduction", ["lower_mean", "quantile_min"])
    return params


def convert_d4td3_params(params: dict[str, Any]) -> dict[str, Any]:
    """Turn raw trial parameters (``trial.params``) into D4TD3/D4PG keyword arguments (the zoo's converter).

    :param params: the sampled values, as :func:`sample_d4td3_params` draws them
    :return: constructor keyword arguments
    """
    params = dict(params)
    train_freq = params.pop("train_freq")
    kwargs = {
        "gamma": 1.0 - params.pop("one_minus_gamma"),
        "batch_size": 2 ** params.pop("batch_size_pow"),
        "train_freq": train_freq,
        "gradient_steps": train_freq,  # one update per env step, as the zoo's own off-policy samplers
        "policy_kwargs": {"net_arch": NET_ARCHS[params.pop("net_arch")]},
        "exploration_noise": params.pop("noise_std"),
        "action_noise": None,  # the yml's noise_type would otherwise win over exploration_noise
        "replay_buffer_kwargs": {"alpha": params.pop("alpha"), "beta0": params.pop("beta0")},
    }
    kwargs.update(params)  # learning_rate, tau, n_steps, n_quantiles (+ policy_delay, target_policy_noise, ...)
    return kwargs


def sample_d4td3_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for D4TD3: the D4PG parts plus policy delay, target smoothing and the twin reduction.

    :param trial: Optuna trial
    :param n_actions: action dimension (unused: the noise is ``exploration_noise``, a std in [-1, 1] units)
    :param n_envs: number of training envs (unused)
    :param additional_args: the zoo's extra arguments (unused: no HER)
    :return: constructor keyword arguments
    """
    return convert_d4td3_params(_suggest(trial, td3_parts=True))


def sample_d4pg_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for D4PG: discount, learning rate, batch, update rate, noise, nets, n-step, quantiles, PER.

    :param trial: Optuna trial
    :param n_actions: action dimension (unused)
    :param n_envs: number of training envs (unused)
    :param additional_args: the zoo's extra arguments (unused)
    :return: constructor keyword arguments
    """
    return convert_d4td3_params(_suggest(trial, td3_parts=False))


def register_samplers() -> None:
    """Add the samplers and converters to ``rl_zoo3.hyperparams_opt`` (``-optimize``, ``--trial-id``)."""
    opt = importlib.import_module("rl_zoo3.hyperparams_opt")
    opt.HYPERPARAMS_SAMPLER.update(d4td3=sample_d4td3_params, d4pg=sample_d4pg_params)
    opt.HYPERPARAMS_CONVERTER.update(d4td3=convert_d4td3_params, d4pg=convert_d4td3_params)


def patch_exp_manager() -> None:
    """Patch ``rl_zoo3.exp_manager``: ``--vec-env subproc`` uses ``SafeSubprocVecEnv``; the yml may name our buffer
    (``replay_buffer_class: NStepPrioritizedReplayBuffer``); callbacks with ``attach_zoo_experiment`` get the run's
    log folder and a test env factory before training.
    """
    from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

    from sb3_d4td3.common.buffers import NStepPrioritizedReplayBuffer
    from sb3_d4td3.common.vec_env import SafeSubprocVecEnv

    exp_manager = importlib.import_module("rl_zoo3.exp_manager")
    exp_manager.SubprocVecEnv = SafeSubprocVecEnv  # read by ExperimentManager.__init__
    # names the zoo's eval() of replay_buffer_class / policy_kwargs strings can see
    for cls in (NStepPrioritizedReplayBuffer, NStepReplayBuffer, ReplayBuffer):
        setattr(exp_manager, cls.__name__, cls)
    manager = exp_manager.ExperimentManager
    if getattr(manager, _PATCHED, False):
        return
    original_learn = manager.learn

    def learn(self: Any, model: Any) -> None:
        for callback in self.callbacks:
            attach = getattr(callback, "attach_zoo_experiment", None)
            if attach is not None:
                attach(log_dir=self.save_path, make_env=lambda self=self: self.create_envs(1, eval_env=True))
        original_learn(self, model)

    manager.learn = learn
    setattr(manager, _PATCHED, True)


def register_all() -> None:
    """Import the zoo and apply everything the import hook applies (for the explicit fallback)."""
    importlib.import_module("rl_zoo3.exp_manager")  # imports rl_zoo3.utils and rl_zoo3.hyperparams_opt
    register_algos()
    register_samplers()
    patch_exp_manager()


def main(argv: list[str] | None = None) -> None:
    """``python -m sb3_d4td3.zoo train|enjoy|record_video [zoo arguments]``: register, then run the zoo command.

    :param argv: command and its arguments (default: ``sys.argv[1:]``)
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        got = repr(argv[0]) if argv else "nothing"
        raise SystemExit(f"usage: python -m sb3_d4td3.zoo {{{'|'.join(COMMANDS)}}} [rl_zoo3 arguments]; got {got}")
    command, rest = argv[0], argv[1:]
    register_all()
    sys.argv = [f"rl_zoo3.{command}", *rest]
    if command == "train":
        importlib.import_module("rl_zoo3.train").train()
    elif command == "enjoy":
        importlib.import_module("rl_zoo3.enjoy").enjoy()
    else:  # record_video is a script (its code is under `if __name__ == "__main__"`)
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    from sb3_d4td3.zoo import main as canonical_main  # the module the hook patched with, not a __main__ copy

    canonical_main()
