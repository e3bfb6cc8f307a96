"""Headless rendering helpers (MuJoCo's EGL backend by default), and what the
third-person view can draw on top of the scene: the predictor's grasp trajectories and
grasp frames (MuJoCo scene user geoms, added after ``update_scene``) and text lines
(Pillow, onto the rendered frame).

    r = make_renderer(world.model, 640, 480)
    r.update_scene(world.data, camera=OVERVIEW_CAMERA, scene_option=overview_option())
    draw_prediction(r.scene, trajectories, selected, g_cur, g_star)
    frame = draw_text(r.render().copy(), ["legend ..."])
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = [
    "ensure_gl_backend", "make_renderer", "render_robot", "overview_option", "add_segment", "add_polyline",
    "add_frame", "draw_prediction", "draw_text", "EpisodeView", "VideoWriter", "OVERLAY_COLOURS",
    "TextLine",
]

#: RGBA colours of the prediction overlay (see :func:`draw_prediction`).
OVERLAY_COLOURS = {
    "mode": (0.35, 0.55, 0.95, 0.8),      # the K predicted grasp trajectories
    "selected": (1.0, 0.45, 0.0, 1.0),    # the selected one
    "g_cur": (1.0, 0.9, 0.1, 1.0),        # dot at the current fused grasp's frame
    "g_star": (0.95, 0.1, 0.85, 1.0),     # dot at the anticipation target's frame
}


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


def overview_option():
    """The ``mujoco.MjvOption`` of the third-person view: MuJoCo's defaults plus the hand's
    shape (geom group :data:`dynamoma.sim.world.HAND_SHAPE_GROUP`), which the wrist camera
    never sees."""
    import mujoco

    from dynamoma.sim.world import HAND_SHAPE_GROUP

    opt = mujoco.MjvOption()
    opt.geomgroup[HAND_SHAPE_GROUP] = 1
    return opt


def _new_geom(scene):
    """The next free user geom of ``scene``, or ``None`` when the scene is full."""
    if scene.ngeom >= scene.maxgeom:
        return None
    scene.ngeom += 1
    return scene.geoms[scene.ngeom - 1]


def add_segment(scene, p0, p1, rgba, width: float, line: bool = False) -> bool:
    """A straight segment from ``p0`` to ``p1`` (world, m) into ``scene``: a capsule of
    radius ``width`` (m), or with ``line`` a line of ``width`` pixels. Returns whether it
    fitted (the scene holds at most ``maxgeom`` geoms)."""
    import mujoco

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    if not (np.isfinite(p0).all() and np.isfinite(p1).all()) or np.allclose(p0, p1):
        return False
    g = _new_geom(scene)
    if g is None:
        return False
    kind = mujoco.mjtGeom.mjGEOM_LINE if line else mujoco.mjtGeom.mjGEOM_CAPSULE
    mujoco.mjv_initGeom(g, kind, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, np.float32))
    mujoco.mjv_connector(g, kind, float(width), p0, p1)
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    return True


def add_polyline(scene, points, rgba, width: float, line: bool = False) -> int:
    """Consecutive segments through ``points`` (n x 3, world, m); see :func:`add_segment`.
    Returns how many were added."""
    pts = np.asarray(points, float)
    return sum(add_segment(scene, a, b, rgba, width, line) for a, b in zip(pts[:-1], pts[1:]))


def add_frame(scene, T, length: float = 0.06, radius: float = 0.003, dot_rgba=None) -> int:
    """A small frame at the 4x4 world pose ``T``: x, y, z axes as red, green, blue capsules
    of ``length`` m, and with ``dot_rgba`` a sphere at its origin. Returns the geoms added."""
    import mujoco

    T = np.asarray(T, float)
    if not np.isfinite(T).all():
        return 0
    n = 0
    for k, rgba in enumerate(((0.9, 0.1, 0.1, 1.0), (0.1, 0.8, 0.1, 1.0), (0.1, 0.2, 0.95, 1.0))):
        n += add_segment(scene, T[:3, 3], T[:3, 3] + length * T[:3, k], rgba, radius)
    if dot_rgba is not None:
        g = _new_geom(scene)
        if g is not None:
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, 2.5 * radius), T[:3, 3],
                                np.eye(3).ravel(), np.asarray(dot_rgba, np.float32))
            g.category = mujoco.mjtCatBit.mjCAT_DECOR
            n += 1
    return n


def draw_prediction(scene, trajectories=None, selected: int | None = None, g_cur=None, g_star=None,
                    colours: dict = OVERLAY_COLOURS) -> int:
    """What the predictor thinks, into ``scene`` (after ``update_scene``, before
    ``render``): the K predicted grasp trajectories (K x T x 9 or T x 9, world; their
    positions) as thin lines, the ``selected`` one as an orange tube with a bead at each
    predicted step, and the grasps ``g_cur`` (yellow dot) and ``g*`` (magenta dot),
    9-D poses, as small frames. Any of them may be ``None``. Returns the geoms added."""
    from dynamoma.kinematics.rotations import pose9_to_matrix

    n = 0
    if trajectories is not None:
        trajs = np.asarray(trajectories, float)
        if trajs.ndim == 2:
            trajs = trajs[None]
        for k, traj in enumerate(trajs):
            if k != selected:
                n += add_polyline(scene, traj[:, :3], colours["mode"], 2.0, line=True)
        if selected is not None and 0 <= selected < len(trajs):
            best = trajs[selected][:, :3]
            n += add_polyline(scene, best, colours["selected"], 0.005)
            for p in best:
                n += add_segment(scene, p, p + np.array([0.0, 0.0, 1e-4]), colours["selected"], 0.009)
    for g, key in ((g_cur, "g_cur"), (g_star, "g_star")):
        if g is not None and np.isfinite(np.asarray(g, float)).all():
            n += add_frame(scene, pose9_to_matrix(np.asarray(g, float)), dot_rgba=colours[key])
    return n


#: A line of text for :func:`draw_text`: a string (white), or pieces ``(text, (r, g, b))``
#: drawn one after the other (colours as 0-255 integers or 0-1 floats).
TextLine = str | Sequence[tuple[str, Sequence[float]]]


def _rgb255(c: Sequence[float]) -> tuple[int, int, int]:
    c = [float(x) for x in c[:3]]
    return tuple(int(round(255 * x)) if max(c) <= 1.0 else int(x) for x in c)


def draw_text(frame: np.ndarray, lines: Sequence[TextLine], top: bool = True, size: int | None = None) -> np.ndarray:
    """``lines`` of text (see :data:`TextLine`) on a darkened band across the top (or the
    bottom) of ``frame`` (H x W x 3 uint8, changed in place and returned); ``size``: font
    height in pixels (default: from the frame's height). Pillow's own font; a Pillow
    built without FreeType falls back to its small bitmap font."""
    from PIL import Image, ImageDraw, ImageFont

    H = frame.shape[0]
    size = size or max(8, H // 34)
    try:
        font = ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):
        font = ImageFont.load_default()
    pad, step = max(2, size // 4), size + max(2, size // 4)
    band = min(H, pad * 2 + step * len(lines))
    y0 = 0 if top else H - band
    region = frame[y0 : y0 + band]
    region[:] = (region.astype(np.uint16) * 2 // 5).astype(np.uint8)  # darken behind the text
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    for i, line in enumerate(lines):
        pieces = [(line, (255, 255, 255))] if isinstance(line, str) else line
        x, y = pad * 2, y0 + pad + i * step
        for text, colour in pieces:
            draw.text((x, y), text, fill=_rgb255(colour), font=font)
            x += draw.textlength(text, font=font)
    frame[:] = np.asarray(img)
    return frame


class EpisodeView:
    """The third-person view of a :class:`~dynamoma.sim.world.World` for videos: the hand's
    shape drawn, a free camera that follows the robot and the object (or the fixed
    :data:`~dynamoma.sim.scene.OVERVIEW_CAMERA` with ``follow=False``), and the
    prediction overlay of :func:`draw_prediction`.

    The follow camera looks at the midpoint of the base and the object from the robot's
    right-hand side (``azimuth``, ``elevation`` in degrees, world frame), backing off with
    their distance; it is smoothed over ``smoothing`` s so that it glides. ``shadows``
    cost about 100 ms a frame with Mesa on a CPU.
    """

    def __init__(self, world, width: int = 640, height: int = 480, follow: bool = True, azimuth: float = 70.0,
                 elevation: float = -24.0, smoothing: float = 0.5, shadows: bool = True) -> None:
        import mujoco

        self.world, self.follow, self.smoothing = world, follow, smoothing
        self.renderer = make_renderer(world.model, width, height)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self.option = overview_option()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.azimuth, self.camera.elevation = azimuth, elevation
        self._last: tuple[float, np.ndarray, float] | None = None  # (time, lookat, distance)

    def reset(self) -> None:
        """Forget the camera's smoothing (a new episode)."""
        self._last = None

    def _aim(self) -> None:
        w = self.world
        base = np.r_[w.q()[:2], 0.6]
        obj = w.object_center()
        lookat = 0.4 * base + 0.6 * obj
        lookat[2] = 0.6 * obj[2] + 0.4 * 0.5
        distance = float(np.clip(1.0 + 0.9 * np.linalg.norm((obj - base)[:2]), 1.6, 4.0))
        t = w.time
        if self._last is not None and self.smoothing > 0:
            t0, l0, d0 = self._last
            a = float(np.clip((t - t0) / self.smoothing, 0.0, 1.0))
            lookat, distance = l0 + a * (lookat - l0), d0 + a * (distance - d0)
        self._last = (t, lookat, distance)
        self.camera.lookat[:] = lookat
        self.camera.distance = distance

    def render(self, trajectories=None, selected: int | None = None, g_cur=None, g_star=None,
               overlay: bool = True) -> np.ndarray:
        """An RGB frame (H x W x 3 uint8) of the world now, with the prediction overlay
        (see :func:`draw_prediction`) unless ``overlay`` is false."""
        r = self.renderer
        if self.follow:
            self._aim()
            r.update_scene(self.world.data, camera=self.camera, scene_option=self.option)
        else:
            from dynamoma.sim.scene import OVERVIEW_CAMERA

            r.update_scene(self.world.data, camera=OVERVIEW_CAMERA, scene_option=self.option)
        if overlay:
            draw_prediction(r.scene, trajectories, selected, g_cur, g_star)
        return r.render().copy()

    def close(self) -> None:
        self.renderer.close()


class VideoWriter:
    """Frames to a video at ``fps``, one :meth:`append` at a time: an MP4 (H.264, through
    the ffmpeg that ``imageio-ffmpeg`` ships) when ``fmt`` is ``"mp4"`` or ``"auto"`` and
    that writer can start, else an animated GIF (``"gif"``, or ``"auto"`` without ffmpeg),
    for which every ``gif_skip``-th frame is kept at half the size (the same duration).
    ``path`` is the file name without its suffix; :attr:`path` is the one written."""

    def __init__(self, path: str | Path, fps: float, fmt: str = "auto", gif_skip: int = 2) -> None:
        import imageio.v2 as imageio

        if fmt not in ("auto", "mp4", "gif"):
            raise ValueError(f"fmt must be 'auto', 'mp4' or 'gif', got {fmt!r}")
        base = Path(path)
        base.parent.mkdir(parents=True, exist_ok=True)
        self.fps, self.frames = float(fps), 0
        self._writer, self._gif = None, None
        if fmt in ("auto", "mp4"):
            try:
                import imageio_ffmpeg  # noqa: F401  the writer's ffmpeg binary

                self.path = base.with_suffix(".mp4")
                self._writer = imageio.get_writer(self.path, format="FFMPEG", fps=self.fps, codec="libx264",
                                                  quality=7, pixelformat="yuv420p", macro_block_size=2)
            except ImportError:
                if fmt == "mp4":
                    raise
        if self._writer is None:
            self.path = base.with_suffix(".gif")
            self._gif, self._skip = [], max(1, int(gif_skip))

    def append(self, frame: np.ndarray) -> None:
        """Add one RGB frame (H x W x 3 uint8; even H and W for the MP4)."""
        if self._writer is not None:
            self._writer.append_data(np.ascontiguousarray(frame))
        elif self.frames % self._skip == 0:
            self._gif.append(np.ascontiguousarray(frame[::2, ::2]))
        self.frames += 1

    def close(self) -> Path:
        """Finish the file; returns its path."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        elif self._gif is not None:
            import imageio.v2 as imageio

            imageio.mimwrite(self.path, self._gif, duration=1000.0 * self._skip / self.fps, loop=0)
            self._gif = None
        return self.path
