"""The learning comparison's suites, and models and envs built from the algorithms' yml entries."""

from __future__ import annotations

import inspect
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from benchmarks.common import RESULTS

ROOT = Path(__file__).resolve().parents[1]
OUT = RESULTS / "learning"
#: checkpoints (model, replay buffer, state) live outside the work tree: ``$SB3_D4TD3_CHECKPOINTS`` or this
CHECKPOINTS_VAR, CHECKPOINTS_DEFAULT = "SB3_D4TD3_CHECKPOINTS", "~/.cache/sb3_d4td3/learning"
#: the dynamics of the issue-15 L2M suites (l2m2d, l2m_long): the original's force laws, the env's default
L2M_DYNAMICS = "osim"
#: the l2m suite's runs were made on the MuJoCo dynamics, the default before "osim" walked
L2M_OLD_DYNAMICS = "mujoco"


@dataclass(frozen=True)
class Suite:
    """One comparison: environments x algorithms x seeds at one budget.

    :param eval_freq: deterministic evaluation every ``eval_freq`` steps on ``eval_episodes`` (0: none)
    :param test_every_updates: Experiment 1's test episode every K updates (0: none)
    :param final_episodes: Experiment 2's fixed-seed episodes on the final model (0: none)
    :param overrides: model keyword arguments over the yml's for every algorithm (``net_arch`` goes into
        ``policy_kwargs``; ``buffer_size`` replaces the default cap at ``n_timesteps``)
    :param env_kwargs: keyword arguments of the env over the yml's ``env_kwargs`` (training, tests, Experiment 2)
    :param variants: ``{label: (algo, model kwargs)}`` for labels in ``algos`` that are not zoo algorithms
    :param seeds: the suite's seeds (default: :data:`SEEDS`)
    :param keep_checkpoint: keep the final checkpoint, so that a later, larger ``n_timesteps`` goes on from it
    :param min_updates: a finished run with fewer gradient updates counts as unfinished and is made again from the
        start (in a folder beside its checkpoints, swapped in when done: until then the old run stays)
    :param budgets: ``{algo: (n_timesteps, ...)}``: the larger budgets an algorithm goes on to after ``n_timesteps``
        (with ``keep_checkpoint``); each writes its ``result.json`` and keeps the one before in ``milestones``
    :param precision: D4TD3's and D4PG's ``precision`` for every run of the suite (None: the yml's); a variant's
        own ``precision`` wins. The L2M suites pin it (the ymls' ``"auto"`` depends on the machine): ``l2m`` and
        ``l2m2d`` the fp32 their runs were made in, ``l2m_long`` ``"auto"`` since its redo (each result records the
        precision it ran in)
    """

    envs: tuple[str, ...]
    algos: tuple[str, ...]
    n_timesteps: int
    checkpoint_freq: int
    overrides: dict[str, Any] = field(default_factory=dict)
    eval_freq: int = 0
    eval_episodes: int = 10
    test_every_updates: int = 0
    final_episodes: int = 0
    final_max_steps: int = 2500
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    variants: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    keep_checkpoint: bool = False
    min_updates: int = 0
    precision: str | None = None
    budgets: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def budgets_of(self, label: str) -> tuple[int, ...]:
        """The budgets (steps) a run of ``label`` is trained to, in order: ``n_timesteps`` and then its ``budgets``."""
        return (self.n_timesteps, *self.budgets.get(label, ()))

    def base_algo(self, label: str) -> str:
        """The zoo algorithm behind an ``algos`` label (the label itself unless it is a variant)."""
        return self.variants[label][0] if label in self.variants else label

    def model_kwargs(self, label: str) -> dict[str, Any]:
        """The suite's ``overrides`` and then the variant's own keyword arguments."""
        return {**self.overrides, **(self.variants[label][1] if label in self.variants else {})}


#: Hopper ablation: D4TD3 with one part removed at a time, D4PG with one of TD3's parts added at a time
ABLATION = {
    "d4td3-no_delay": ("d4td3", {"policy_delay": 1}),
    "d4td3-no_target_noise": ("d4td3", {"target_policy_noise": 0.0}),
    "d4td3-first_critic": ("d4td3", {"actor_critic": "first"}),
    "d4td3-no_per": ("d4td3", {"prioritized_replay": False}),
    "d4td3-1step": ("d4td3", {"n_steps": 1}),
    "d4pg-twin": ("d4pg", {"n_critics": 2}),
    "d4pg-delay": ("d4pg", {"policy_delay": 2}),
    "d4pg-target_noise": ("d4pg", {"target_policy_noise": 0.2, "target_noise_clip": 0.5}),
}


SUITES = {
    # 100k steps, [256, 256] nets for all; each algorithm's own yml otherwise (TQC: the RL Zoo's)
    "mujoco": Suite(
        envs=("Hopper-v5", "Walker2d-v5"),
        algos=("td3", "tqc", "d4pg", "d4td3"),
        n_timesteps=100_000,
        checkpoint_freq=10_000,
        overrides={"net_arch": [256, 256]},
        eval_freq=5_000,
        eval_episodes=10,
    ),
    # the paper's L2M config (22 envs, [512, 512, 256], 10 updates per 22 steps), cut to 20k updates
    "l2m": Suite(
        envs=("L2MWalkAround-v0",),
        algos=("td3", "d4pg", "d4td3"),
        n_timesteps=55_000,  # 11k learning starts + 2000 x 22 steps: 20k updates
        checkpoint_freq=11_000,
        test_every_updates=500,
        final_episodes=50,
        env_kwargs={"dynamics": L2M_OLD_DYNAMICS},
        precision="fp32",
    ),
    # issue 15: the paper's configuration (the package ymls) on the planar walker, 100k updates
    "l2m2d": Suite(
        envs=("L2MWalkAround-v0",),
        algos=("d4td3", "d4pg", "td3"),  # D4TD3 first: a session that finishes one run finishes the paper's
        n_timesteps=231_000,  # 11k learning starts + 100k updates / 10 x 22 steps
        checkpoint_freq=11_000,
        min_updates=100_000,  # the runs resumed before checkpoints moved after their rollout's updates made 99,990
        # (a resume past learning starts lost one training call): those are made again
        test_every_updates=500,
        final_episodes=50,
        env_kwargs={"model": "2D", "dynamics": L2M_DYNAMICS},
        precision="fp32",  # made before the L2M ymls moved to bf16
    ),
    # issue 15: D4TD3 on the 3D walker, at least 300k updates; the checkpoint stays, so raising n_timesteps (2_211_000:
    # 1M updates) goes on from it in a later session. Its first run (bf16 on AMX, 299,990 updates: its resume lost a
    # training call) lost its checkpoint with its machine; it is made again in "auto", bf16 only where native (emulated
    # bf16 is ~20x slower than fp32), and the result records the precision it ran in
    "l2m_long": Suite(
        envs=("L2MWalkAround-v0",),
        algos=("d4td3",),
        # 11k learning starts + updates x 2.2 steps: 671_000 is 300k updates (its result: the first milestone),
        # 891_000 400k, 1_001_000 450k, 1_111_000 500k; raised a step at a time, each budget's result kept in the
        # next one's milestones
        n_timesteps=1_111_000,
        checkpoint_freq=22_000,
        test_every_updates=500,
        final_episodes=50,
        env_kwargs={"model": "3D", "dynamics": L2M_DYNAMICS},
        seeds=(0,),
        keep_checkpoint=True,
        min_updates=300_000,
        precision="auto",
    ),
    # issue 15: which of D4TD3's parts hold it near 300 on Hopper (the mujoco suite's d4td3 and d4pg: references)
    "ablation": Suite(
        envs=("Hopper-v5",),
        algos=tuple(ABLATION),
        n_timesteps=100_000,
        checkpoint_freq=10_000,
        overrides={"net_arch": [256, 256]},
        eval_freq=5_000,
        eval_episodes=10,
        variants=ABLATION,
    ),
    # issue 14: bf16 D4TD3 against the mujoco suite's fp32 seeds
    "mujoco_bf16": Suite(
        envs=("Hopper-v5",),
        algos=("d4td3-bf16",),
        n_timesteps=100_000,
        checkpoint_freq=10_000,
        overrides={"net_arch": [256, 256]},
        eval_freq=5_000,
        eval_episodes=10,
        variants={"d4td3-bf16": ("d4td3", {"precision": "bf16"})},
    ),
    # issue 14: bf16 D4TD3 on the l2m2d suite's configuration cut to 30k updates, against the first 30k updates of
    # l2m2d's fp32 D4TD3 seeds (where two of them have begun to walk)
    "l2m2d_bf16": Suite(
        envs=("L2MWalkAround-v0",),
        algos=("d4td3-bf16",),
        n_timesteps=77_000,  # 11k learning starts + 30k updates / 10 x 22 steps
        checkpoint_freq=11_000,
        test_every_updates=500,
        final_episodes=50,
        env_kwargs={"model": "2D", "dynamics": L2M_DYNAMICS},
        variants={"d4td3-bf16": ("d4td3", {"precision": "bf16"})},
    ),
}
# issue 36: the paper's Table 2 on the paper's task (3D, the package ymls), seed 0: D4TD3, D4PG and TD3 to 300k updates
# each (11k learning starts + 300k updates x 2.2 steps), then D4TD3 on to the paper's 1M (milestones at 600k and 800k).
# Models without their buffers are kept in the tree (latest/) at every checkpoint, so a lost checkpoint goes on from
# there with a fresh buffer. Precision: the ymls' (D4TD3 "auto", bf16 where native; D4PG fp32, its bf16 parity open)
SUITES["l2m3d"] = replace(
    SUITES["l2m_long"],
    algos=("d4td3", "td3", "d4pg"),
    n_timesteps=671_000,
    budgets={"d4td3": (1_331_000, 1_771_000, 2_211_000)},
    min_updates=0,
    precision=None,
)
# issue 36: the planar agent that ships (agents/), made again as l2m2d's D4TD3 seed 0 (its model was not kept), in
# "auto" precision; its latest model stays in the tree
SUITES["l2m2d_agent"] = replace(
    SUITES["l2m2d"], algos=("d4td3",), seeds=(0,), keep_checkpoint=True, min_updates=0, precision="auto"
)
SEEDS = (0, 1, 2)


def load_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """The yml entry the RL Zoo would use: ``hyperparams/<algo>.yml`` where it has the env, else the zoo's own file
    (``-v5`` -> ``-v4``)."""
    import rl_zoo3

    paths = [ROOT / "hyperparams" / f"{algo}.yml", Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"]
    for path in paths:
        if not path.is_file():
            continue
        with open(path) as file:
            entries = yaml.safe_load(file)
        for key in (env_id, env_id.replace("-v5", "-v4")):
            if key in entries:
                return dict(entries[key])
    raise ValueError(f"env_id: {env_id!r} has no entry in {' or '.join(str(p) for p in paths)}")


def build_model(algo: str, entry: dict[str, Any], suite: Suite, seed: int, env: Any) -> tuple[Any, dict[str, str]]:
    """A fresh model from the yml entry and the suite's overrides (``net_arch`` into ``policy_kwargs``, any other
    model keyword argument, a variant's own; ``buffer_size`` capped at the budget unless overridden).

    :param algo: a label of ``suite.algos`` (a zoo algorithm or one of ``suite.variants``)
    :param entry: the algorithm's yml entry for the env (:func:`load_hyperparams`; not modified)
    :return: the model, and its keyword arguments as text (for the results)
    """
    import torch as th
    from stable_baselines3.common.noise import NormalActionNoise

    from sb3_d4td3.zoo import register_all

    register_all()
    from rl_zoo3.utils import ALGOS

    hp = dict(entry)
    for key in ("n_timesteps", "n_envs", "env_kwargs", "callback"):
        hp.pop(key, None)
    unsupported = {"normalize", "env_wrapper", "frame_stack", "vec_env_wrapper"} & set(hp)
    if unsupported:
        raise ValueError(f"hyperparams: {sorted(unsupported)} are not supported by this runner")
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(hp.get(key), str):
            hp[key] = eval(hp[key], {"dict": dict, "nn": th.nn})  # the zoo's convention for these strings
    overrides = suite.model_kwargs(algo)
    if "net_arch" in overrides:
        hp["policy_kwargs"] = {**hp.get("policy_kwargs", {}), "net_arch": overrides["net_arch"]}
    algo_class = ALGOS[suite.base_algo(algo)]
    if suite.precision is not None and "precision" in inspect.signature(algo_class).parameters:
        hp["precision"] = suite.precision  # D4TD3 and D4PG; SB3's TD3 and TQC have no such argument
    hp.update({key: value for key, value in overrides.items() if key not in ("net_arch", "buffer_size")})
    if hp.get("prioritized_replay", True) is False and "replay_buffer_kwargs" in hp:  # alpha, beta0: prioritized only
        rb = {k: v for k, v in hp["replay_buffer_kwargs"].items() if k not in ("alpha", "beta0")}
        hp["replay_buffer_kwargs"] = rb
        if not rb:
            del hp["replay_buffer_kwargs"]
    noise_type, noise_std = hp.pop("noise_type", None), hp.pop("noise_std", 0.1)
    if noise_type is not None:
        if noise_type != "normal":
            raise ValueError(f"noise_type: only 'normal' is supported, got {noise_type!r}")
        n_act = env.action_space.shape[0]
        hp["action_noise"] = NormalActionNoise(np.zeros(n_act), noise_std * np.ones(n_act))
    cap = max(suite.budgets_of(algo))  # a run never holds more transitions than its last budget has steps
    hp["buffer_size"] = int(overrides.get("buffer_size", min(int(hp.get("buffer_size", 1_000_000)), cap)))
    model = algo_class(env=env, seed=seed, device="cpu", verbose=0, **hp)
    return model, {key: repr(value) for key, value in hp.items()}


def env_kwargs(entry: dict[str, Any], suite: Suite | None = None) -> dict[str, Any]:
    """The yml entry's ``env_kwargs`` and then the suite's."""
    return {**(entry.get("env_kwargs") or {}), **(suite.env_kwargs if suite is not None else {})}


def make_env(entry: dict[str, Any], env_id: str, seed: int, suite: Suite | None = None) -> Any:
    """The training VecEnv: the yml entry's ``n_envs`` (DummyVecEnv: one core per run) and ``env_kwargs`` (and
    the suite's)."""
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_d4td3  # noqa: F401  (registers L2MWalkAround-v0)

    kwargs = env_kwargs(entry, suite) or None
    return make_vec_env(env_id, n_envs=int(entry.get("n_envs", 1)), seed=seed, env_kwargs=kwargs)


def run_dir(suite_name: str, algo: str, env_id: str, seed: int) -> Path:
    """``benchmarks/results/learning/<suite>/<algo>/<env>_<seed + 1>`` (zoo run ids start at 1)."""
    return OUT / suite_name / algo / f"{env_id}_{seed + 1}"


def checkpoint_dir(suite_name: str, algo: str, env_id: str, seed: int) -> Path:
    """``~/.cache/sb3_d4td3/learning/<suite>/<algo>/<env>_<seed + 1>`` (or under ``$SB3_D4TD3_CHECKPOINTS``)."""
    root = Path(os.environ.get(CHECKPOINTS_VAR) or CHECKPOINTS_DEFAULT).expanduser()
    return root / suite_name / algo / f"{env_id}_{seed + 1}"


def jobs(suites: list[str], seeds: list[int]) -> list[tuple[str, str, str, int]]:
    """Every (suite, algo, env, seed) among each suite's own seeds, seed-major: each finished seed gives a complete
    table."""
    return [
        (name, algo, env_id, seed)
        for seed in seeds
        for name in suites
        if seed in SUITES[name].seeds
        for env_id in SUITES[name].envs
        for algo in SUITES[name].algos
    ]
