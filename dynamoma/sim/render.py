"""Headless rendering helpers (MuJoCo's EGL backend by default)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["ensure_gl_backend", "render_robot"]


def ensure_gl_backend() -> None:
    """Pick a headless OpenGL backend before MuJoCo creates a context.

    ``MUJOCO_GL`` is respected when set; otherwise EGL is used (works on this CPU with
    Mesa). Call before the first ``mujoco.Renderer``.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def make_renderer(model, width: int, height: int):
    """A ``mujoco.Renderer`` with a clear error if no OpenGL backend can start."""
    ensure_gl_backend()
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # the GL stack raises several types, none specific
        raise RuntimeError(
            f"cannot start an OpenGL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {exc}. "
            "Headless machines need EGL (libegl1 + Mesa) or OSMesa; set MUJOCO_GL accordingly."
        ) from exc


def render_robot(out: Path, width: int = 960, height: int = 720, q: np.ndarray | None = None) -> Path:
    """Render the shipped robot (ready posture unless ``q``) from the overview camera, and
    beside it what its wrist camera sees; write a PNG to ``out``."""
    import mujoco
    from PIL import Image

    from dynamoma.kinematics import RobotModel
    from dynamoma.sim.robot_spec import CAMERA_NAME, set_configuration
    from dynamoma.sim.scene import OVERVIEW_CAMERA, build_scene

    robot = RobotModel.shipped()
    model = build_scene(robot).compile()
    data = mujoco.MjData(model)
    set_configuration(robot, model, data, robot.ready() if q is None else q)
    mujoco.mj_forward(model, data)
    renderer = make_renderer(model, width, height)
    renderer.update_scene(data, camera=OVERVIEW_CAMERA)
    overview = renderer.render().copy()
    cam = robot.camera
    renderer.close()
    wrist_renderer = make_renderer(model, cam.width, cam.height)
    wrist_renderer.update_scene(data, camera=CAMERA_NAME)
    wrist = wrist_renderer.render().copy()
    wrist_renderer.close()
    # Inset the wrist view (upscaled 2x) in the top-left corner.
    inset = np.kron(wrist, np.ones((2, 2, 1), dtype=np.uint8))
    h, w = inset.shape[:2]
    if h + 8 <= height and w + 8 <= width:
        overview[4 : 8 + h, 4 : 8 + w] = 255
        overview[6 : 6 + h, 6 : 6 + w] = inset
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(overview).save(out)
    return out
