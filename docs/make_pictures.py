"""The README's pictures of the walker: ``python docs/make_pictures.py`` writes ``docs/images/walker.png`` and
``docs/images/walk.gif``.

The walk is the original's (osim-rl, OpenSim) 10 s reflex-controller walk on the planar model, recorded in
``../shared/reference/l2m2019_reflex_walk_2d.npz``: its joint angles (``body_obs``) and pelvis position
(``pelvis_pos``) set kinematically on ``L2MWalkAround-v0`` (``model="2D"``, difficulty 0) and its muscles coloured
by the recorded excitations (``action``), rendered with the env's own ``rgb_array`` scene (the target-velocity
arrow at the pelvis; blue inactive, red fully active muscles). The still is a larger frame at step 169
(``--still-step``: a push-off, the most active muscles), with the ground reaction forces drawn. Needs an OpenGL
backend (``MUJOCO_GL=egl`` or ``osmesa`` headless) and Pillow.

``--policy MODEL.zip`` also writes ``docs/images/learned_walk.gif``: that agent's deterministic episode from reset
seed ``--policy-seed`` on the same planar walker (the learning comparison's Experiment 2 plays seeds 0-49), from
the env itself, not from a recording. ``--video MP4`` writes it from a video instead, as ``python -m
rl_zoo3.record_video`` records a shipped agent (``agents/``, the README's command): every frame that ``--fps`` and
``--speed`` keep, at ``--size``; then only ``learned_walk.gif`` is written.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / ".." / "shared" / "reference" / "l2m2019_reflex_walk_2d.npz"
OUT = ROOT / "docs" / "images"
#: body_obs columns -> (joint, sign): the observation's joint angles and pelvis pitch in MuJoCo's coordinates
JOINT_OBS = {
    "pelvis_tilt": (1, -1.0),
    **{f"hip_flexion_{s}": (9 + 44 * k + 4, -1.0) for k, s in enumerate("rl")},
    **{f"knee_angle_{s}": (9 + 44 * k + 5, 1.0) for k, s in enumerate("rl")},
    **{f"ankle_angle_{s}": (9 + 44 * k + 6, -1.0) for k, s in enumerate("rl")},
}


def set_pose(env, body_obs: np.ndarray, pelvis_pos: np.ndarray, excitation: np.ndarray) -> None:
    """The recorded pose on the env's model (knee translations on the dynamics' own knee functions) and activations =
    excitations."""
    import mujoco

    m, d = env.model, env.data
    d.qpos[m.joint("pelvis_tx").qposadr[0]] = pelvis_pos[0]
    d.qpos[m.joint("pelvis_ty").qposadr[0]] = body_obs[0]
    for name, (col, sign) in JOINT_OBS.items():
        d.qpos[m.joint(name).qposadr[0]] = sign * body_obs[col]
    d.qvel[:] = 0.0
    sim = getattr(env, "sim", None)  # "osim" dynamics: the original's knee splines, Thelen activations, contact
    if sim is not None:
        sim.knee.place(m, d)
        sim.muscles.a[:] = excitation  # what the renderer colours the muscles by
    else:  # "mujoco" dynamics: the model's own coupling polynomials and muscle activations
        for e in np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_JOINT):
            q1, q2 = m.jnt_qposadr[m.eq_obj1id[e]], m.jnt_qposadr[m.eq_obj2id[e]]
            d.qpos[q1] = m.qpos0[q1] + np.polyval(m.eq_data[e, 4::-1], d.qpos[q2] - m.qpos0[q2])
        d.act[m.actuator_actadr[: m.nu]] = excitation
    mujoco.mj_forward(m, d)
    if sim is not None:
        sim.contact.apply(d)  # the feet's Hunt-Crossley forces at this pose (at rest: the elastic part), for the arrows


def frames(ref, width: int, height: int, steps, contact_forces: bool = False):
    from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv

    env = L2MWalkAroundEnv(
        difficulty=0, model="2D", render_mode="rgb_array", width=width, height=height, render_contact_forces=contact_forces
    )
    env.reset(seed=0, options={"init_pose": ref["init_pose"]})
    try:
        for t in steps:
            # body_obs row t + 1 is the state after step t, driven by action[t]
            set_pose(env, ref["body_obs"][t + 1], ref["pelvis_pos"][t], ref["action"][t])
            yield env.render()
    finally:
        env.close()


def main(argv: list[str] | None = None) -> None:
    from PIL import Image

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", type=Path, default=REFERENCE)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--still-step", type=int, default=169)
    p.add_argument("--gif-steps", type=int, default=300, help="steps of the walk in the GIF (0.01 s each)")
    p.add_argument("--fps", type=int, default=10)
    p.add_argument("--speed", type=float, default=0.8, help="playback speed (1 = real time)")
    p.add_argument("--size", type=int, nargs=2, default=(320, 240), metavar=("W", "H"))
    p.add_argument("--policy", type=Path, default=None, help="a saved agent: also write learned_walk.gif")
    p.add_argument("--algo", default="d4td3", help="its RL Zoo algorithm name")
    p.add_argument("--policy-seed", type=int, default=2, help="reset seed of its episode")
    p.add_argument("--video", type=Path, default=None, help="an rl_zoo3.record_video mp4: only learned_walk.gif")
    args = p.parse_args(argv)
    if args.video is not None:
        import imageio.v3 as iio

        args.out.mkdir(parents=True, exist_ok=True)
        every = max(1, round(args.speed * iio.immeta(args.video)["fps"] / args.fps))  # video frames per GIF frame
        images = [Image.fromarray(f).resize(tuple(args.size)) for f in iio.imiter(args.video)][::every]
        save_gif(images, args.out / "learned_walk.gif", args.fps)
        print(f"wrote {args.out / 'learned_walk.gif'} ({(args.out / 'learned_walk.gif').stat().st_size / 1024:.0f} KB)")
        return
    ref = dict(np.load(args.reference))
    args.out.mkdir(parents=True, exist_ok=True)
    still = next(frames(ref, 800, 600, [args.still_step], contact_forces=True))
    Image.fromarray(still).save(args.out / "walker.png", optimize=True)
    every = max(1, round(args.speed * 100 / args.fps))  # env steps per GIF frame
    steps = range(0, min(args.gif_steps, len(ref["action"])), every)
    images = [Image.fromarray(f) for f in frames(ref, *args.size, steps)]
    save_gif(images, args.out / "walk.gif", args.fps)
    written = ["walker.png", "walk.gif"]
    if args.policy is not None:
        policy = policy_frames(args.policy, args.algo, args.policy_seed, *args.size, args.gif_steps, every)
        save_gif([Image.fromarray(f) for f in policy], args.out / "learned_walk.gif", args.fps)
        written.append("learned_walk.gif")
    for name in written:
        print(f"wrote {args.out / name} ({(args.out / name).stat().st_size / 1024:.0f} KB)")


def policy_frames(path: Path, algo: str, seed: int, width: int, height: int, steps: int, every: int):
    """Every ``every``-th frame of a saved agent's first ``steps`` steps (deterministic actions, reset ``seed``)."""
    import gymnasium as gym
    from rl_zoo3.utils import ALGOS

    from sb3_d4td3.zoo import register_all

    register_all()
    model = ALGOS[algo].load(str(path), device="cpu", custom_objects={"learning_rate": 0.0, "lr_schedule": lambda _: 0.0})
    env = gym.make("L2MWalkAround-v0", model="2D", render_mode="rgb_array", width=width, height=height, max_episode_steps=2500)
    obs, _ = env.reset(seed=seed)
    try:
        for t in range(steps):
            if t % every == 0:
                yield env.render()
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                return
    finally:
        env.close()


def save_gif(images: list, path: Path, fps: int) -> None:
    """A looping GIF with one shared palette, from a mosaic of frames (keeps the rarer reds): smaller, no per-frame
    colour flicker."""
    from PIL import Image

    width, height = images[0].size
    sample = images[:: max(1, len(images) // 8)]
    mosaic = Image.new("RGB", (width, height * len(sample)))
    for i, im in enumerate(sample):
        mosaic.paste(im, (0, height * i))
    palette = mosaic.quantize(colors=40, method=Image.Quantize.MEDIANCUT)
    gif = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    gif[0].save(path, save_all=True, append_images=gif[1:], duration=round(1000 / fps), loop=0, optimize=True)


if __name__ == "__main__":
    main()
