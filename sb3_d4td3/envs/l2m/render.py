"""Rendering of the L2M walker: offscreen RGB frames and MuJoCo's passive viewer, with a camera tracking the pelvis."""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np
from gymnasium import logger


def tracking_camera(model: mujoco.MjModel) -> mujoco.MjvCamera:
    """A camera following the pelvis from the walker's left side, slightly above."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    cam.distance, cam.azimuth, cam.elevation = 3.0, 135.0, -15.0
    return cam


class Rendering:
    """The env's renderer: created on the first ``render()``, closed with the env.

    :param env: the env (its ``model``, ``data``, ``render_mode`` and ``metadata``)
    :param width: image width (``rgb_array``)
    :param height: image height (``rgb_array``)
    """

    def __init__(self, env: Any, width: int, height: int) -> None:
        if int(width) < 1 or int(height) < 1:
            raise ValueError(f"width and height must be positive, got {width!r}, {height!r}")
        self.env, self.width, self.height = env, int(width), int(height)
        self._renderer: mujoco.Renderer | None = None
        self._viewer: Any = None
        self._camera = tracking_camera(env.model)
        self._last_sync = 0.0

    def reset(self) -> None:
        if self.env.render_mode == "human":
            self.render()

    def step(self) -> None:
        if self.env.render_mode == "human":
            self.render()

    def render(self) -> np.ndarray | None:
        mode, model, data = self.env.render_mode, self.env.model, self.env.data
        if mode is None:
            logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human' to the env")
            return None
        if mode == "rgb_array":
            if self._renderer is None:
                vis = model.vis.global_
                vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight, self.height)
                try:
                    self._renderer = mujoco.Renderer(model, self.height, self.width)
                except Exception as err:  # no OpenGL context: the error type depends on the backend
                    raise RuntimeError(
                        f"rgb_array rendering needs OpenGL; headless, set MUJOCO_GL=egl or MUJOCO_GL=osmesa ({err})"
                    ) from err
            self._renderer.update_scene(data, camera=self._camera)
            return self._renderer.render()
        if self._viewer is None:
            from mujoco import viewer  # needs a display; imported only for human mode

            self._viewer = viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
            with self._viewer.lock():
                cam = self._viewer.cam
                cam.type, cam.trackbodyid = self._camera.type, self._camera.trackbodyid
                cam.distance, cam.azimuth, cam.elevation = self._camera.distance, self._camera.azimuth, self._camera.elevation
        if self._viewer.is_running():
            # real time: one env step per 1 / render_fps seconds
            wait = self._last_sync + 1.0 / self.env.metadata["render_fps"] - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            self._viewer.sync()
            self._last_sync = time.perf_counter()
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
