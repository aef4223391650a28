"""The original env (osim-rl 3.0.11's ``L2M2019Env`` on OpenSim 4.6) on ``env_speed``'s two workloads.

Run by ``python -m benchmarks.env_speed`` in the original's own environment (``make original``: ``.venv-original``),
as ``.venv-original/bin/python benchmarks/original_speed.py WORKLOAD N_STEPS``; it imports neither this package nor
anything of ours, and prints one JSON line: steps per CPU-second (``time.process_time``, one core) and CPU
microseconds per step by part: ``integrate`` (OpenSim's integration of the step: physics, muscles and contact
together, which OpenSim does not split), ``observation`` (the state description and the observation),
``reset`` (the resets, spread over the steps), ``rest`` (the reward, the target field, the rest of ``step``).

Workloads (the same in ``env_speed``):

- ``random_3d``: the 3D model, difficulty 3, uniform random excitations in [0, 1] (seed 0), reset on every fall;
- ``reflex_2d``: osim-rl's reflex controller (``OsimReflexCtrl(mode='2D')``, the reference's 37 parameters) on the
  planar model, difficulty 0, from the reference walk's init pose (it walks: no reset).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"
PARTS = ("integrate", "observation", "reset", "rest")


_DEPTH: dict[str, int] = {}


def _timed(owner: object, name: str, part: str, totals: dict[str, float]) -> None:
    """Wrap ``owner.name`` (an instance attribute) to add its CPU time to ``totals[part]``: the outermost call of
    the part only (the observation's methods call each other)."""
    method = getattr(owner, name)

    def run(*args, **kwargs):
        _DEPTH[part] = _DEPTH.get(part, 0) + 1
        start = time.process_time()
        try:
            return method(*args, **kwargs)
        finally:
            _DEPTH[part] -= 1
            if _DEPTH[part] == 0:
                totals[part] += time.process_time() - start

    setattr(owner, name, run)


def run(workload: str, n_steps: int) -> dict:
    from osim.env import L2M2019Env

    totals = dict.fromkeys(PARTS, 0.0)
    if workload == "random_3d":
        env = L2M2019Env(visualize=False, difficulty=3, seed=0)
        reset_kwargs: dict = {"project": True, "seed": 0, "obs_as_dict": False}
        actions = np.random.default_rng(0).uniform(0.0, 1.0, (n_steps, 22))
        controller = None
    elif workload == "reflex_2d":
        from osim.control.osim_loco_reflex_song2019 import OsimReflexCtrl

        walk = np.load(REFERENCE / "l2m2019_reflex_walk_2d.npz")
        env = L2M2019Env(visualize=False, difficulty=0, seed=0)
        env.change_model(model="2D", difficulty=0, seed=0)
        reset_kwargs = {"project": True, "seed": 0, "init_pose": walk["init_pose"], "obs_as_dict": True}
        controller, params, actions = OsimReflexCtrl(mode="2D", dt=0.01), walk["params"], None
    else:
        raise ValueError(f"workload must be 'random_3d' or 'reflex_2d', got {workload!r}")
    model = env.osim_model
    _timed(model, "integrate", "integrate", totals)
    for name in ("compute_state_desc", "get_state_desc"):
        _timed(model, name, "observation", totals)
    for name in ("get_observation", "get_observation_dict"):
        _timed(env, name, "observation", totals)
    obs = env.reset(**reset_kwargs)
    for part in totals:
        totals[part] = 0.0
    resets, start = 0, time.process_time()
    for i in range(n_steps):
        if controller is not None:
            controller.set_control_params(params)
            action = controller.update(obs)
        else:
            action = actions[i]
        obs, _, done, _ = env.step(action, project=True, obs_as_dict=controller is not None)
        if done:
            t0 = time.process_time()
            obs = env.reset(**{**reset_kwargs, "seed": resets + 1})
            totals["reset"] += time.process_time() - t0
            resets += 1
    cpu = time.process_time() - start
    totals["rest"] = cpu - sum(totals[p] for p in PARTS if p != "rest")
    return {
        "workload": workload,
        "n_steps": n_steps,
        "resets": resets,
        "steps_per_cpu_s": n_steps / cpu,
        "us_per_step": {part: 1e6 * totals[part] / n_steps for part in PARTS},
    }


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1], int(sys.argv[2]))))
