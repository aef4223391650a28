"""The rendered scene: muscles coloured by activation, the target, the target-velocity arrow, the ground forces;
and the visual parts of the MJCF leave the physics bit-identical."""

import mujoco
import numpy as np
import pytest

from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv

W, H = 160, 120


def _env(**kwargs) -> L2MWalkAroundEnv:
    env = L2MWalkAroundEnv(render_mode="rgb_array", width=W, height=H, **kwargs)
    env.reset(seed=0)
    try:
        env.render()
    except RuntimeError as err:
        env.close()
        pytest.skip(f"no OpenGL here: {err}")
    return env


def _count(frame: np.ndarray, colour: str) -> int:
    f = frame.astype(int)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    masks = {
        "yellow": (r > 120) & (g > 0.7 * r) & (b < 0.35 * r),  # the target
        "green": (g > 120) & (r < 0.6 * g) & (b < 0.6 * g),  # the target-velocity arrow
        "cyan": (g > 120) & (b > 120) & (r < 0.4 * g),  # the ground reaction forces
    }
    return int(masks[colour].sum())


def _redness(frame: np.ndarray, mask: np.ndarray) -> float:
    f = frame.astype(float)
    return float((f[..., 0] - f[..., 2])[mask].mean())


@pytest.mark.parametrize("dynamics", ["mujoco", "osim"])
def test_muscles_coloured_by_activation(dynamics):
    """Full excitation turns the muscle pixels red, zero excitation blue (same start, 5 steps of 0.01 s)."""
    frames = []
    for u in (0.0, 1.0):
        env = _env(difficulty=0, dynamics=dynamics, model="2D" if dynamics == "osim" else "3D")
        for _ in range(5):
            env.step(np.full(22, u))
        frames.append(env.render())
        env.close()
    zero, full = frames
    differ = np.abs(full.astype(int) - zero.astype(int)).max(axis=2) > 30
    assert differ.sum() > 50
    assert _redness(full, differ) > _redness(zero, differ) + 60


def test_muscle_colour_follows_activation_each_frame():
    env = _env(difficulty=0, dynamics="mujoco")  # activations in data.act
    act = env.data.act[env.model.actuator_actadr[: env.model.nu]]
    assert act.max() < 0.1
    zero = env.render()
    env.data.act[:] = 1.0  # same pose: only the colours change
    full = env.render()
    differ = np.abs(full.astype(int) - zero.astype(int)).max(axis=2) > 30
    assert differ.sum() > 50 and _redness(full, differ) > _redness(zero, differ) + 100
    env.data.act[:] = 0.0
    np.testing.assert_array_equal(env.render(), env.render())
    assert not (np.abs(env.render().astype(int) - zero.astype(int)).max(axis=2) > 30).sum() > 10
    env.close()


def test_target_drawn_at_difficulty_3():
    env = _env(difficulty=3)
    pelvis = env.data.xpos[env.model.body("pelvis").id][:2].copy()
    env.field.p_sink[:] = pelvis + np.array([1.0, 1.0])  # in the tracking camera's view, beside the walker
    assert _count(env.render(), "yellow") > 200
    env.field.p_sink[:] = pelvis + np.array([5.0, -8.0])  # behind the camera
    assert _count(env.render(), "yellow") == 0
    env.close()
    env = _env(difficulty=0)  # no sink
    assert _count(env.render(), "yellow") == 0
    env.close()


def test_target_velocity_arrow():
    env = _env(difficulty=0)  # 1.4 m/s forward
    assert _count(env.render(), "green") > 20
    env._v_tgt[:] = 0.0
    assert _count(env.render(), "green") == 0
    env.close()


@pytest.mark.parametrize("dynamics", ["mujoco", "osim"])
def test_contact_forces_when_asked(dynamics):
    counts = []
    for flag in (False, True):
        env = _env(difficulty=0, dynamics=dynamics, model="2D" if dynamics == "osim" else "3D", render_contact_forces=flag)
        for _ in range(3):
            env.step(np.zeros(22))
        assert len(env._rendering.foot_forces()) == 2  # standing: both feet on the floor
        counts.append(_count(env.render(), "cyan"))
        env.close()
    assert counts[0] == 0 and counts[1] > 10


def _trajectory(model: mujoco.MjModel, steps: int = 300) -> np.ndarray:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        data.ctrl[:] = rng.uniform(0.0, 1.0, model.nu)
        mujoco.mj_step(model, data)
        out.append(np.concatenate([data.qpos, data.qvel, data.act, data.sensordata]))
    return np.array(out)


def test_visual_parts_do_not_change_physics():
    """Bone sizes, muscle widths, colours, textures and lights: mj_step trajectories stay bit-identical."""
    spec = mujoco.MjSpec.from_file(str(l2m_model.XML_PATH))
    bones = [g for g in spec.geoms if g.contype == 0 and g.conaffinity == 0 and g.group == 1]
    assert len(bones) >= 9
    for g in bones:
        g.size = 2.5 * np.asarray(g.size)
        g.rgba = [0.5, 0.5, 0.5, 1.0]
    for t in spec.tendons:
        t.width = 0.002
    spec.delete(spec.light("sun"))
    spec.geom("floor").material = ""
    for m in list(spec.materials):
        spec.delete(m)
    for t in list(spec.textures):
        spec.delete(t)
    np.testing.assert_array_equal(
        _trajectory(mujoco.MjModel.from_xml_path(str(l2m_model.XML_PATH))), _trajectory(spec.compile())
    )


def test_human_mode_draws_the_same_decor(monkeypatch):
    """``human``: the passive viewer gets the muscle colours and the target/arrow geoms in its ``user_scn``."""
    import contextlib

    from mujoco import viewer

    class FakeViewer:
        def __init__(self, model, data, **kwargs):
            self.cam, self.opt = mujoco.MjvCamera(), mujoco.MjvOption()
            self.user_scn = mujoco.MjvScene(model, maxgeom=100)
            self.synced = 0

        def lock(self):
            return contextlib.nullcontext()

        def is_running(self):
            return True

        def sync(self):
            self.synced += 1

        def close(self):
            pass

    monkeypatch.setattr(viewer, "launch_passive", FakeViewer)
    env = L2MWalkAroundEnv(difficulty=3, render_mode="human")
    env.reset(seed=0)
    env.step(np.ones(22))
    handle = env._rendering._viewer
    assert handle.synced == 2 and handle.cam.type == mujoco.mjtCamera.mjCAMERA_TRACKING and handle.opt.geomgroup[2] == 0
    assert handle.user_scn.ngeom == 4  # target post, ball and disc; the arrow
    muscles = env.model.actuator_trnid[: env.model.nu, 0]
    assert (env.model.tendon_rgba[muscles, 0] > env.model.tendon_rgba[muscles, 2]).all()  # activations ~1: red
    env.close()
