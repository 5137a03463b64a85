"""Offscreen video of evaluation episodes with MuJoCo's renderer, written as an animated GIF.

Rendering needs an OpenGL context: on a headless machine set ``MUJOCO_GL=egl`` before mujoco is
imported (play.py does this for ``--video``). Library code never sets it. Where no context can be
made, :class:`VideoRecorder` raises :class:`VideoUnavailable` with the reason in one line.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np


class VideoUnavailable(RuntimeError):
    """No OpenGL context for offscreen rendering on this machine."""


class VideoRecorder:
    """Renders one world's states (``qpos`` rows) with a camera that follows the base."""

    def __init__(self, model: mujoco.MjModel, width: int = 480, height: int = 360, fps: float = 25.0) -> None:
        """Make the renderer; raises :class:`VideoUnavailable` if no GL context can be created."""
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:  # the GL backends raise many different types
            backend = os.environ.get("MUJOCO_GL", "default")
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise VideoUnavailable(f"no OpenGL context (MUJOCO_GL={backend}): {first[:120]}") from None
        # The simulated models carry no lights or materials: light the scene with the headlight
        # and tint the robot's collision geoms (only vis/rgba fields change, not the physics).
        model.vis.headlight.ambient[:] = 0.45
        model.vis.headlight.diffuse[:] = 0.6
        robot = model.geom_bodyid > 0
        model.geom_rgba[robot] = [0.95, 0.55, 0.15, 1.0]
        model.geom_rgba[~robot] = [0.55, 0.6, 0.55, 1.0]
        self._model = model
        self._data = mujoco.MjData(model)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self._camera.trackbodyid = 1
        self._camera.distance = 3.0
        self._camera.elevation = -20.0
        self._camera.azimuth = 135.0
        self.fps = fps
        self.frames: list[np.ndarray] = []

    def add(self, qpos: np.ndarray) -> None:
        """Render the state ``qpos`` [nq] and keep the frame."""
        self._data.qpos[:] = qpos
        mujoco.mj_forward(self._model, self._data)
        self._renderer.update_scene(self._data, camera=self._camera)
        self.frames.append(self._renderer.render().copy())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the frames as an animated GIF (temporary file + rename)."""
        from PIL import Image

        if not self.frames:
            raise ValueError("no frames to write")
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        images = [Image.fromarray(frame) for frame in self.frames]
        images[0].save(
            tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / self.fps), loop=0
        )
        os.replace(tmp, path)
        return path

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()
