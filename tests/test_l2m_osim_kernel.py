"""The compiled ``"osim"`` step (``csrc/osim_kernel.c``) against its oracle, the NumPy classes (``backend="numpy"``).

The kernel evaluates the NumPy code's expressions in the same order, so the two agree to the last bit when NumPy's
``exp`` / ``expm1`` are the C library's (:func:`test_bitwise_equal_with_the_c_librarys_exp`). NumPy's own SIMD
``exp`` / ``expm1`` (AVX-512 builds round 3-4% of results one ulp differently) seed differences that stay, relative
to each quantity's largest magnitude, below 4e-11 for positions, velocities, fibre lengths and forces over 1, 20 and
100 steps (activations stay identical: no exp in their update); the observed fibre velocity, the inverse of the steep
force-velocity curve at low activation, magnifies its fibre length's 1e-13 to 3e-10. Tolerances: 1e-9 of the scale
(3e-9 for the fibre velocity) after 1 and 20 steps, 1e-7 after 100 (the differences do not grow: achieved 1e-10).
"""

import ctypes
import ctypes.util
import types
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sb3_d4td3  # noqa: F401  (registers the env)
from sb3_d4td3.common import native
from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m import osim_dynamics, osim_kernel, osim_sim
from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv
from sb3_d4td3.envs.l2m.osim_sim import OsimSimulator

DATA = np.load(Path(__file__).parent / "data" / "l2m_osim_reference.npz")
needs_kernel = pytest.mark.skipif(not osim_kernel.available(), reason=f"no compiled kernel: {osim_kernel.REASON}")
# one leg hyperextended at the knee, plantarflexed past the ankle's limit, abducted into the adduction limit
LIMIT_POSE = np.array([0.0, 0.0, 0.94, 0.0, 0.75, 0.1, 0.09, -0.45, 0.0, -0.2, 0.05, 0.3])


@pytest.fixture(autouse=True)
def _in_tmp_dir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT


def _env(backend: str, model: str, muscle_substeps: int = osim_sim.MUSCLE_SUBSTEPS) -> L2MWalkAroundEnv:
    env = L2MWalkAroundEnv(difficulty=0, model=model, dynamics="osim")
    params = l2m_model.load_params()
    env.sim = OsimSimulator(env.model, env.data, params, env.n_substeps, muscle_substeps, backend=backend)
    assert env.sim.backend == backend
    return env


def _scenario(name: str) -> tuple[str, np.ndarray | None, np.ndarray]:
    """(model, init_pose, excitations (100, 22)) of a scenario."""
    if name == "random_3d":  # standing on both feet: contact and friction from the first step
        return "3D", None, np.random.default_rng(0).uniform(0.0, 1.0, (100, 22))
    if name == "reflex_2d":  # the reflex controller's recorded excitations from its walking pose
        return "2D", DATA["reflex_init_pose"], DATA["reflex_action"]
    t = 0.01 * np.arange(100)[:, None]  # a smooth sequence from a pose past the joint limits
    return "3D", LIMIT_POSE, 0.3 + 0.25 * np.sin(2 * np.pi * 1.5 * t + np.linspace(0.0, 6.0, 22)[None, :])


def _state(env: L2MWalkAroundEnv) -> dict[str, np.ndarray]:
    sim, d = env.sim, env.data
    f, length, v = sim.muscles.observation()
    return {
        "qpos": d.qpos.copy(),
        "qvel": d.qvel.copy(),
        "activation": sim.muscles.a.copy(),
        "fibre_length": sim.muscles.lce.copy(),
        "obs_f": f,
        "obs_l": length,
        "obs_v": v,
        "foot_force": sim.contact.foot_force.copy(),
        "ctrl": d.ctrl.copy(),
        "qfrc_applied": d.qfrc_applied.copy(),
        "xfrc_applied": d.xfrc_applied.copy(),
        "dof_damping": env.model.dof_damping.copy(),
    }


def _errors(a: dict, b: dict) -> dict[str, float]:
    """Largest difference of each quantity, relative to the quantity's largest magnitude."""
    return {k: float(np.abs(a[k] - b[k]).max() / max(np.abs(b[k]).max(), 1e-300)) for k in b}


def _run(scenario: str, n_steps: int, check_at: tuple[int, ...]) -> dict[int, dict[str, float]]:
    model, pose, excitations = _scenario(scenario)
    envs = [_env("c", model), _env("numpy", model)]
    obs = [e.reset(seed=0, options={"init_pose": pose} if pose is not None else None)[0] for e in envs]
    np.testing.assert_array_equal(obs[0], obs[1])  # the reset is NumPy's in both
    errors, limits_on = {}, 0
    for t, u in enumerate(excitations[:n_steps], start=1):
        out = [e.step(u) for e in envs]  # stepped on past a fall (the limit scenario falls at step 86)
        limits_on += bool(envs[1].model.dof_damping[envs[1].sim.limits.dof].any())
        if t in check_at:
            errors[t] = _errors(_state(envs[0]), _state(envs[1]))
            np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-5, atol=1e-5)  # float32 observation
    assert (envs[1].sim.contact.foot_force[:, 2] > 0).any(), "the feet must touch the ground"
    if scenario == "limits_3d":
        assert limits_on >= min(n_steps, 20), "the limit forces must act (over the first 20 steps at least)"
    return errors


@needs_kernel
@pytest.mark.parametrize("scenario", ["random_3d", "reflex_2d", "limits_3d"])
def test_kernel_matches_numpy_over_20_steps(scenario):
    for t, errors in _run(scenario, 20, (1, 20)).items():
        assert (v := errors.pop("obs_v")) < 3e-9, f"step {t}: obs_v off by {v:.1e} of its scale"  # achieved 3e-10
        worst = max(errors, key=errors.get)
        assert errors[worst] < 1e-9, f"step {t}: {worst} off by {errors[worst]:.1e} of its scale ({errors})"  # 4e-11


@needs_kernel
@pytest.mark.parametrize("scenario", ["random_3d", "reflex_2d", "limits_3d"])
def test_kernel_stays_close_to_numpy_over_100_steps(scenario):
    errors = _run(scenario, 100, (100,))[100]
    worst = max(errors, key=errors.get)
    assert errors[worst] < 1e-7, f"{worst} off by {errors[worst]:.1e} of its scale ({errors})"  # achieved 1e-10


def _libm_numpy() -> types.SimpleNamespace:
    """``numpy`` with ``exp`` / ``expm1`` from the C library, as the kernel calls them."""
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    shim = types.SimpleNamespace(**{k: getattr(np, k) for k in dir(np) if not k.startswith("__")})
    for name in ("exp", "expm1"):
        f = getattr(libm, name)
        f.restype, f.argtypes = ctypes.c_double, [ctypes.c_double]
        ufunc = np.frompyfunc(f, 1, 1)
        setattr(shim, name, lambda x, _u=ufunc: np.asarray(_u(x), dtype=np.float64))
    return shim


@needs_kernel
@pytest.mark.skipif(ctypes.util.find_library("m") is None, reason="no separate C math library")
@pytest.mark.parametrize("scenario", ["random_3d", "limits_3d"])
def test_bitwise_equal_with_the_c_librarys_exp(scenario, monkeypatch):
    """Same equations, same order of operations: identical to the bit once both use the same exp and expm1."""
    monkeypatch.setattr(osim_dynamics, "np", _libm_numpy())
    for t, errors in _run(scenario, 10, (1, 10)).items():
        assert not any(errors.values()), f"step {t}: {errors}"


@needs_kernel
@pytest.mark.skipif(ctypes.util.find_library("m") is None, reason="no separate C math library")
def test_bitwise_equal_with_two_fibre_steps_per_physics_step(monkeypatch):
    monkeypatch.setattr(osim_dynamics, "np", _libm_numpy())
    envs = [_env("c", "3D", muscle_substeps=2), _env("numpy", "3D", muscle_substeps=2)]
    for e in envs:
        e.reset(seed=0)
    for u in _scenario("random_3d")[2][:3]:
        for e in envs:
            e.step(u)
    errors = _errors(_state(envs[0]), _state(envs[1]))
    assert not any(errors.values()), errors


@needs_kernel
def test_profiled_kernel_step_times_its_parts_and_changes_nothing():
    envs = [_env("c", "3D"), _env("c", "3D")]
    for e in envs:
        e.reset(seed=0)
    envs[1].sim.profile = True
    for u in _scenario("random_3d")[2][:3]:
        for e in envs:
            e.step(u)
    errors = _errors(_state(envs[0]), _state(envs[1]))
    assert not any(errors.values()), errors
    timers = envs[1].sim.timers
    assert set(timers) == {"physics", "muscles", "contact"} and all(v > 0 for v in timers.values())


def test_the_kernel_is_built():
    """The locked install builds it (so the tests exercise the fast path): set SB3_D4TD3_PURE_PYTHON where none can be."""
    if native.pure_python():
        pytest.skip("SB3_D4TD3_PURE_PYTHON is set")
    assert osim_kernel.available(), osim_kernel.REASON
    assert gym.make("L2MWalkAround-v0", dynamics="osim").unwrapped.sim.backend == "c"


def test_backend_argument(monkeypatch):
    m = l2m_model.load_model("3D", "osim")
    d, params = mujoco.MjData(m), l2m_model.load_params()
    with pytest.raises(ValueError, match=r"backend must be one of \('auto', 'c', 'numpy'\), got 'C'"):
        OsimSimulator(m, d, params, 40, backend="C")
    assert OsimSimulator(m, d, params, 40, backend="numpy").backend == "numpy"
    # without the compiled library: "c" says why, "auto" warns once (how to build it) and steps in NumPy
    monkeypatch.setattr(osim_kernel, "_LIB", None)
    monkeypatch.setattr(osim_kernel, "REASON", "the compiled kernel is not there: build it with `pip install -e .`")
    monkeypatch.setattr(osim_sim, "_warned_no_kernel", False)
    with pytest.raises(RuntimeError, match=r"backend='c': the compiled kernel is not there: build it with `pip install"):
        OsimSimulator(m, d, params, 40, backend="c")
    with pytest.warns(UserWarning, match=r"stepping in NumPy.*pip install -e"):
        sim = OsimSimulator(m, d, params, 40)
    assert sim.backend == "numpy" and sim._kernel is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        OsimSimulator(m, d, params, 40)  # once
    mujoco.mj_resetDataKeyframe(m, d, m.key(l2m_model.INIT_KEYFRAME).id)
    mujoco.mj_forward(m, d)
    sim.reset()
    sim.step(np.full(22, 0.2))  # the fallback steps
    assert np.isfinite(d.qpos).all() and d.time > 0.0
