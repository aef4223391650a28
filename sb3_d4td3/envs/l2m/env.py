"""``L2MWalkAround-v0``: the NeurIPS 2019 Learn to Move walker (osim-rl's ``L2M2019Env``) on MuJoCo.

22 muscle excitations in [0, 1] are held for 0.01 s per step; the observation is the original's 339-vector
(see :mod:`.observation`), its dict form or the compact 101-vector; the reward is round 2's by default
(round 1 for difficulties 0-2, as the original); the target field is :mod:`.target_field`'s.

Deliberate departures from the original:

- no one-step reward lag: the footstep reward and target bonus are paid on the step they happen (the
  original computed the reward before updating footsteps and targets);
- round 1's time-limit bonus ``10 + 10 dt`` no longer crashes when no footstep lands on the last step
  (``dt`` is then the time since the last footstep);
- ``reset(seed=0)`` seeds (the original ignored falsy seeds), and all draws use the env's ``np_random``;
- at difficulty 3, after the second target no new sink is drawn and no further bonus is paid.

Simulation: each step runs ``round(0.01 / timestep)`` MuJoCo steps with ``mj_step``'s forward pass moved to
the end, so ``env.unwrapped.data`` always holds the forward-computed state after the step and the observed
forces, contacts and muscle values belong to it (as the original's). After editing ``data`` by hand, call
``mujoco.mj_forward``. With ``dynamics="osim"`` the step is :class:`~sb3_d4td3.envs.l2m.osim_sim.OsimSimulator`'s
(``env.sim``; ``ctrl`` then holds the tendon forces, ``env.sim.muscles.a`` the activations); after editing ``data``
by hand, call ``mujoco.mj_forward`` and ``env.sim.reset_forces()``. If MuJoCo flags a diverging simulation (and
resets the state), or the norm of ``qvel`` exceeds ``MAX_QVEL``, the episode terminates with
``info["physics_unstable"] = True`` and that step pays 0.
Observations are float32.

Time limit: ``time_limit`` (default 1000 steps at difficulties 0-2, 2500 at 3) truncates the episode and
triggers the time-limit payment. ``gym.make(..., max_episode_steps=N)`` sets it to N (see
:class:`~sb3_d4td3.envs.l2m.wrappers.TimeLimitSync`); when wrapping by hand in ``TimeLimit``, pass the
same ``time_limit``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sb3_d4td3.envs import L2M_MAX_EPISODE_STEPS
from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m.body import OBS_LEG_JOINTS, OBS_LEG_SIGNS, BodyReader
from sb3_d4td3.envs.l2m.observation import N_BODY, N_FIELD, dict_space, obs_to_dict
from sb3_d4td3.envs.l2m.render import Rendering
from sb3_d4td3.envs.l2m.reward import REWARD_TERMS, FootstepReward
from sb3_d4td3.envs.l2m.target_field import CENTRE, TargetField

DT = 0.01  # s per env step
FALL_HEIGHT = 0.6  # m, pelvis height that ends the episode
# |qvel| (norm, rad/s and m/s) above which a state is a blow-up: walking stays well below (peaks near 200)
MAX_QVEL = 1000.0
DIFFICULTIES = (0, 1, 2, 3)
TIME_LIMIT = {0: 1000, 1: 1000, 2: 1000, 3: L2M_MAX_EPISODE_STEPS}
OBSERVATION_MODES = ("full", "compact")
#: ``"mujoco"``: MuJoCo's muscles, soft contacts and limits (fitted to the original); ``"osim"``: the original's
#: Thelen 2003 muscles, Hunt-Crossley contact and coordinate limit forces, computed between MuJoCo steps (:mod:`.osim_sim`)
DYNAMICS = l2m_model.DYNAMICS
_MAX_QVEL_SQ = MAX_QVEL**2
_DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)
_INFO_KEYS = {k: f"reward_{k}" for k in REWARD_TERMS}
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
_FIELD_AT_PELVIS = [CENTRE, N_FIELD // 2 + CENTRE]  # v_tgt_field (fwd, left) at local (0, 0)
INIT_POSE_FIELDS = (
    "v_fwd", "v_right", "pelvis_ty", "trunk_lean",
    "r_hip_abd", "r_hip_ext", "r_knee_ext", "r_ankle_plantarflex",
    "l_hip_abd", "l_hip_ext", "l_knee_ext", "l_ankle_plantarflex",
)  # fmt: skip
# init_pose entries 3.. -> (joint, sign): the observation's signs
_POSE_JOINTS = [("pelvis_tilt", -1.0)] + [
    (f"{j}_{s}", sign) for s in "rl" for j, sign in zip(OBS_LEG_JOINTS, OBS_LEG_SIGNS, strict=True)
]


def _check_pose(init_pose: Any, name: str) -> np.ndarray | None:
    if init_pose is None:
        return None
    pose = np.asarray(init_pose, dtype=np.float64)
    if pose.shape != (len(INIT_POSE_FIELDS),) or not np.isfinite(pose).all():
        raise ValueError(f"{name} must be {len(INIT_POSE_FIELDS)} finite values {INIT_POSE_FIELDS}, got {init_pose!r}")
    return pose


class L2MWalkAroundEnv(gym.Env):
    """The L2M2019 walker: 22 muscles, a target velocity field, footstep rewards.

    :param difficulty: 0 (constant field 1.4 m/s forward), 1, 2 (round 1) or 3 (round 2, default)
    :param reward_round: 1 or 2; default 1 at difficulties 0-2, 2 at 3
    :param observation_mode: ``"full"`` (the 339-vector) or ``"compact"`` (97 body values, target velocity
        at the pelvis and its difference from the pelvis velocity: 101)
    :param obs_as_dict: return the original's observation dict (full mode only)
    :param time_limit: steps per episode; default 1000 (difficulties 0-2) or 2500 (3)
    :param init_pose: the original's 12-field initial pose (``INIT_POSE_FIELDS``); default standing still
    :param model: ``"3D"`` (default) or ``"2D"``, osim-rl's planar model (``change_model(model='2D')``): pelvis
        list, rotation and lateral translation and both hip adductions locked at 0 (the pose's ``v_right`` and
        hip abductions are then ignored); actions and observations keep their sizes
    :param dynamics: ``"osim"`` (default: the original's compliant-tendon Thelen muscles with fibre state,
        Hunt-Crossley contact and coordinate limit forces, computed between MuJoCo steps; see :mod:`.osim_sim`) or
        ``"mujoco"`` (MuJoCo's own muscles, soft contact and solver limits, fitted to the original at rest: ~4x
        faster, but the original's reflex controller falls on it after 193 steps)
    :param render_mode: ``None``, ``"rgb_array"`` (offscreen; ``MUJOCO_GL=egl`` or ``osmesa`` headless) or ``"human"``
    :param width: image width for ``rgb_array``
    :param height: image height for ``rgb_array``
    :param render_contact_forces: also draw each foot's ground reaction force as an arrow (rendering only; the
        scene always shows the muscles coloured by activation, the target and the target-velocity arrow)
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": round(1 / DT)}

    def __init__(
        self,
        difficulty: int = 3,
        reward_round: int | None = None,
        observation_mode: str = "full",
        obs_as_dict: bool = False,
        time_limit: int | None = None,
        init_pose: Any = None,
        model: str = "3D",
        dynamics: str = "osim",
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        render_contact_forces: bool = False,
    ) -> None:
        if isinstance(difficulty, bool) or difficulty not in DIFFICULTIES:
            raise ValueError(f"difficulty must be one of {DIFFICULTIES}, got {difficulty!r}")
        if reward_round is None:
            reward_round = 2 if difficulty == 3 else 1
        if reward_round not in (1, 2):
            raise ValueError(f"reward_round must be 1, 2 or None, got {reward_round!r}")
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}")
        if obs_as_dict and observation_mode != "full":
            raise ValueError("obs_as_dict=True needs observation_mode='full'")
        if time_limit is not None and (
            isinstance(time_limit, bool) or not isinstance(time_limit, (int, np.integer)) or time_limit < 1
        ):
            raise ValueError(f"time_limit must be a positive int or None, got {time_limit!r}")
        if model not in l2m_model.MODELS:
            raise ValueError(f"model must be one of {l2m_model.MODELS}, got {model!r}")
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.difficulty, self.reward_round = int(difficulty), reward_round
        self.observation_mode, self.obs_as_dict = observation_mode, bool(obs_as_dict)
        self.time_limit = TIME_LIMIT[self.difficulty] if time_limit is None else int(time_limit)
        self.init_pose = _check_pose(init_pose, "init_pose")
        self.render_mode = render_mode

        self.model_variant, self.dynamics = model, dynamics
        self.model = l2m_model.load_model(model, dynamics)
        self.data = mujoco.MjData(self.model)
        self._key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, l2m_model.INIT_KEYFRAME)
        self.n_substeps = max(1, round(DT / self.model.opt.timestep))
        self._integrate = self._integrator()
        self.sim = None
        self._excitation = self.data.ctrl  # MuJoCo's muscles take the excitations as ctrl
        if dynamics == "osim":
            from sb3_d4td3.envs.l2m.osim_sim import OsimSimulator

            self.sim = OsimSimulator(self.model, self.data, l2m_model.load_params(), self.n_substeps)
            self._excitation = np.zeros(self.model.nu)  # ctrl carries the tendon forces
        self._reader = BodyReader(self.model, l2m_model.muscle_params(self.model), fibre_state=self.sim is not None)
        jid = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j, _ in _POSE_JOINTS]
        self._pose_fields = np.array([3 + i for i, j in enumerate(jid) if j >= 0])  # the planar model lacks some
        self._pose_q = self.model.jnt_qposadr[[j for j in jid if j >= 0]]
        self._pose_sign = np.array([s for (_, s), j in zip(_POSE_JOINTS, jid, strict=True) if j >= 0])
        self.field = TargetField(self.difficulty, DT)
        self.rewarder = FootstepReward(reward_round, DT)
        self._rendering = Rendering(self, width, height, contact_forces=render_contact_forces)

        self.action_space = spaces.Box(0.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        n_obs = N_FIELD + N_BODY if observation_mode == "full" else N_BODY + 4
        if self.obs_as_dict:
            self.observation_space = dict_space()
        else:
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float32)
        self._obs = np.zeros(N_FIELD + N_BODY)
        self._obs_field, self._obs_body = self._obs[:N_FIELD], self._obs[N_FIELD:]
        self._q_height = int(self._reader.q_pelvis[1])
        self._compact = np.zeros(N_BODY + 4)
        self._elapsed = 0
        self._v_tgt = np.zeros(2)

    # --- simulation ----------------------------------------------------------------------------------
    def _integrator(self):
        """One physics step from an already forward-computed state (``mj_step`` with its forward pass moved)."""
        m, d, kind = self.model, self.data, self.model.opt.integrator
        if kind == mujoco.mjtIntegrator.mjINT_EULER:
            return lambda: mujoco.mj_Euler(m, d)
        if kind == mujoco.mjtIntegrator.mjINT_RK4:
            return lambda: mujoco.mj_RungeKutta(m, d, 4)
        if kind in (mujoco.mjtIntegrator.mjINT_IMPLICIT, mujoco.mjtIntegrator.mjINT_IMPLICITFAST):
            return lambda: mujoco.mj_implicit(m, d)
        return lambda: mujoco.mj_step(m, d)  # unknown integrator: recompute the forward pass

    def _simulate(self) -> None:
        """Advance 0.01 s; the state stays forward-computed so the observation is of the new state."""
        if self.sim is not None:
            self.sim.step(self._excitation)
            return
        m, d = self.model, self.data
        mujoco.mj_fwdActuation(m, d)  # the new excitations only change act_dot (forces follow activations)
        self._integrate()
        if self.n_substeps > 1:
            mujoco.mj_step(m, d, self.n_substeps - 1)
        mujoco.mj_forward(m, d)

    def _apply_pose(self, pose: np.ndarray) -> None:
        d, r, nq = self.data, self._reader, self.model.nq
        d.qvel[r.v_pelvis[0] - nq] = pose[0]
        if r.v_pelvis[2] < nq + self.model.nv:  # v_right: the planar model has no lateral translation
            d.qvel[r.v_pelvis[2] - nq] = pose[1]
        d.qpos[r.q_pelvis[1]] = pose[2]
        d.qpos[self._pose_q] = self._pose_sign * pose[self._pose_fields]
        m = self.model
        for e in np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_JOINT):  # knee translations follow the angle
            q1, q2 = m.jnt_qposadr[m.eq_obj1id[e]], m.jnt_qposadr[m.eq_obj2id[e]]
            x = d.qpos[q2] - m.qpos0[q2]
            d.qpos[q1] = m.qpos0[q1] + np.polyval(m.eq_data[e, 4::-1], x)

    # --- gymnasium API -------------------------------------------------------------------------------
    @property
    def body_reader(self) -> BodyReader:
        """The reader of the observation's 97 body values from the simulator state, as ``step`` uses it."""
        return self._reader

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Stand at the ``init`` keyframe (activations 0.05), or ``options["init_pose"]`` / ``init_pose``."""
        super().reset(seed=seed)
        options = {} if options is None else options
        if not isinstance(options, dict) or set(options) - {"init_pose"}:
            raise ValueError(f"options must be None or a dict with keys ('init_pose',), got {options!r}")
        pose = _check_pose(options.get("init_pose"), "options['init_pose']")
        pose = self.init_pose if pose is None else pose
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        if pose is not None:
            self._apply_pose(pose)
        mujoco.mj_forward(self.model, self.data)
        if self.sim is not None:
            self.sim.reset()
        self._elapsed = 0
        self._warnings = 0
        self._read()
        self.field.reset(self.np_random, self._reader.position)
        self.rewarder.reset()
        self._rendering.reset()
        return self._observation(), self._info(dict.fromkeys(REWARD_TERMS, 0.0), False)

    def step(self, action: Any):
        """Hold the 22 excitations (clipped to [0, 1]) for 0.01 s."""
        # float32/float64 arrays of the right shape are used as they are (the clip below casts exactly)
        a = action if type(action) is np.ndarray and action.dtype in _FLOAT_DTYPES else np.asarray(action, np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        # one reduction: a finite sum of squares means finite values (an overflow falls back to the exact check)
        if not math.isfinite(np.dot(a, a)) and not np.isfinite(a).all():
            raise ValueError(f"action must be finite values in [0, 1], got {action!r}")
        data = self.data
        ctrl = self._excitation
        np.maximum(a, 0.0, out=ctrl)  # clip to [0, 1], in place
        np.minimum(ctrl, 1.0, out=ctrl)
        self._simulate()
        self._elapsed += 1
        reader = self._reader
        self._read()
        fallen = bool(data.qpos[self._q_height] < FALL_HEIGHT)
        qvel = data.qvel
        # a blow-up no warning reports, or MuJoCo's reset after a divergence (the pelvis then drops: fallen)
        unstable = not np.dot(qvel, qvel) < _MAX_QVEL_SQ or (fallen and self._diverged())
        fallen = fallen or unstable
        at_limit = self._elapsed >= self.time_limit
        self._field_obs()  # v_tgt at the pelvis of the field being followed (before a target update)
        reached = self.field.update(reader.position, self.np_random) if not unstable else False
        act = data.act if self.sim is None else self.sim.muscles.a
        reward, terms, new = self.rewarder.step(
            reader.foot_up, float(np.dot(act, act)), reader.velocity, self._v_tgt, reached, fallen, at_limit
        )
        if reached:
            self._field_obs()
        if self.render_mode is not None:
            self._rendering.step()
        if unstable:  # not physics: the episode ends and the step pays nothing
            reward, terms = 0.0, dict.fromkeys(REWARD_TERMS, 0.0)
        info = self._info(terms, new)
        if unstable:
            info["physics_unstable"] = True
        return self._observation(fresh_field=False), reward, fallen, at_limit, info

    def _read(self) -> None:
        if self.sim is None:
            self._reader.read(self.data, self._obs_body)
        else:
            self._reader.read(self.data, self._obs_body, self.sim.muscles.observation(), self.sim.contact.foot_force)

    def _diverged(self) -> bool:
        """Whether MuJoCo flagged a diverging simulation (and reset the state) since the last check."""
        count = sum(int(self.data.warning[w].number) for w in _DIVERGENCE_WARNINGS)
        diverged, self._warnings = count > self._warnings, count
        return diverged

    def _field_obs(self) -> None:
        r = self._reader
        _, self._v_tgt = self.field.local_field(r.position, r.yaw, out=self._obs_field)

    def _observation(self, fresh_field: bool = True):
        if fresh_field:
            self._field_obs()
        if self.obs_as_dict:
            return obs_to_dict(self._obs)
        if self.observation_mode == "full":
            return self._obs.astype(np.float32)
        c = self._compact
        c[:N_BODY] = self._obs[N_FIELD:]
        c[N_BODY : N_BODY + 2] = self._obs[_FIELD_AT_PELVIS]
        c[N_BODY + 2 : N_BODY + 4] = c[N_BODY : N_BODY + 2] - self._obs[N_FIELD + 3 : N_FIELD + 5]
        return c.astype(np.float32)

    def _info(self, terms: dict[str, float], new_footstep: bool) -> dict[str, Any]:
        info: dict[str, Any] = {_INFO_KEYS[k]: v for k, v in terms.items()}
        info["reward_footstep"] = terms["footstep_duration"] + terms["footstep_velocity"] + terms["footstep_effort"]
        info["footsteps"] = self.rewarder.n_footsteps
        info["new_footstep"] = new_footstep
        info["targets_reached"] = self.field.targets_reached
        info["pelvis_pos"], info["pelvis_vel"] = self._reader.pelvis_pos_vel()  # (x fwd, y left, z up)
        info["v_tgt"] = self._v_tgt
        if self.difficulty > 0:
            info["p_sink"] = self.field.p_sink.copy()
        return info

    def render(self):
        """An RGB frame (``rgb_array``) or a refresh of the passive viewer (``human``)."""
        return self._rendering.render()

    def close(self) -> None:
        self._rendering.close()
