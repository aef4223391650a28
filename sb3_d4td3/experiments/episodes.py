"""One deterministic test episode on a ``VecEnv`` of one env: the loop shared by both experiments, and what the
agent did in it (:class:`EpisodeRecord`)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecNormalize


@dataclass
class EpisodeRecord:
    """What an agent did in one episode, from the env's ``info``: the reward by term and how it moved.

    A field is None where the env does not report it. L2M reports all of them; MuJoCo's locomotion envs their reward
    terms, ``x_position`` and ``x_velocity`` (distance and speed along x, no target).

    :param reward: the episode's total reward
    :param steps: its length
    :param terms: each ``info["reward_<term>"]`` summed over the episode, keyed by ``<term>`` (L2M: alive,
        footstep_duration, footstep_velocity, footstep_effort, target_bonus, time_limit_bonus, and footstep, the sum
        of the three footstep terms)
    :param footsteps: footsteps taken (``info["footsteps"]`` at the end)
    :param distance: horizontal distance the pelvis travelled, along its path (m)
    :param distance_to_target: the pelvis's displacement along the target direction at each step, summed (m):
        ``sum_t dp_t . v_tgt_t / |v_tgt_t|``
    :param mean_speed: mean horizontal speed of the pelvis (m/s)
    :param mean_target_speed: mean target speed at the pelvis, ``|v_tgt|`` (m/s)
    :param targets_reached: targets reached (``info["targets_reached"]`` at the end)
    """

    reward: float = 0.0
    steps: int = 0
    terms: dict[str, float] = field(default_factory=dict)
    footsteps: int | None = None
    distance: float | None = None
    distance_to_target: float | None = None
    mean_speed: float | None = None
    mean_target_speed: float | None = None
    targets_reached: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats rounded to 6 significant digits)."""

        def rounded(value: Any) -> Any:
            if isinstance(value, float):
                return float(f"{value:.6g}")
            return {k: rounded(v) for k, v in value.items()} if isinstance(value, dict) else value

        return {k: rounded(v) for k, v in asdict(self).items()}


class _Recorder:
    """Accumulates an :class:`EpisodeRecord` from the infos of each step (and the reset's)."""

    def __init__(self, reset_info: dict[str, Any] | None) -> None:
        self.record = EpisodeRecord()
        self._position = self._pos(reset_info or {})
        self._speeds: list[float] = []
        self._target_speeds: list[float] = []

    @staticmethod
    def _pos(info: dict[str, Any]) -> np.ndarray | None:
        if "pelvis_pos" in info:
            return np.asarray(info["pelvis_pos"], dtype=float)[:2]
        if "x_position" in info:
            return np.array([float(info["x_position"]), float(info.get("y_position", 0.0))])
        return None

    def step(self, reward: float, info: dict[str, Any]) -> None:
        record = self.record
        record.reward += reward
        record.steps += 1
        for key, value in info.items():
            if key.startswith("reward_") and isinstance(value, (int, float, np.number)):
                term = key[len("reward_") :]
                record.terms[term] = record.terms.get(term, 0.0) + float(value)
        position = self._pos(info)
        if position is not None:
            if self._position is not None:
                moved = position - self._position
                record.distance = (record.distance or 0.0) + float(math.hypot(*moved))
                v_tgt = np.asarray(info["v_tgt"], dtype=float)[:2] if "v_tgt" in info else None
                if v_tgt is not None and np.linalg.norm(v_tgt) > 0:
                    along = float(moved @ v_tgt / np.linalg.norm(v_tgt))
                    record.distance_to_target = (record.distance_to_target or 0.0) + along
            self._position = position
        if "pelvis_vel" in info:
            self._speeds.append(float(np.linalg.norm(np.asarray(info["pelvis_vel"], dtype=float)[:2])))
        elif "x_velocity" in info:
            self._speeds.append(abs(float(info["x_velocity"])))
        if "v_tgt" in info:
            self._target_speeds.append(float(np.linalg.norm(np.asarray(info["v_tgt"], dtype=float)[:2])))
        for key in ("footsteps", "targets_reached"):
            if key in info:
                setattr(record, key, int(info[key]))

    def finish(self) -> EpisodeRecord:
        if self._speeds:
            self.record.mean_speed = float(np.mean(self._speeds))
        if self._target_speeds:
            self.record.mean_target_speed = float(np.mean(self._target_speeds))
        return self.record


def play_episode(
    model: Any, env: VecEnv, seed: int | None = None, max_steps: int | None = None, record: list | None = None
) -> tuple[float, int]:
    """Play one episode with deterministic actions (no exploration noise) and return its raw reward and length.

    :param model: anything with SB3's ``predict(obs, deterministic=True)``
    :param env: a ``VecEnv`` holding one env (a ``VecNormalize`` reports its original, unnormalized rewards)
    :param seed: reset seed of the episode (None: the env's own next reset)
    :param max_steps: cap on the episode's length, on top of the env's own time limit (None: no cap)
    :param record: a list to append the episode's :class:`EpisodeRecord` to (None: none kept)
    :return: the episode's total reward and its number of steps
    """
    if seed is not None:
        env.seed(seed)
    obs = env.reset()
    reset_infos = getattr(env, "reset_infos", None)
    recorder = _Recorder(reset_infos[0] if reset_infos else None) if record is not None else None
    total, steps, done = 0.0, 0, False
    while not done and (max_steps is None or steps < max_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, dones, infos = env.step(action)
        if isinstance(env, VecNormalize):  # the raw reward, never a normalized one
            reward = env.get_original_reward()
        step_reward = float(np.asarray(reward).reshape(-1)[0])
        total += step_reward
        steps, done = steps + 1, bool(dones[0])
        if recorder is not None:
            recorder.step(step_reward, infos[0])
    if record is not None and recorder is not None:
        record.append(recorder.finish())
    return total, steps
