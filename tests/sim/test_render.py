import numpy as np
from PIL import Image

from dynamoma.sim.render import render_robot


def test_render_robot_writes_a_picture_with_the_robot_in_it(tmp_path):
    out = render_robot(tmp_path / "robot.png", width=320, height=240)
    img = np.asarray(Image.open(out))
    assert img.shape == (240, 320, 3)
    # Not a blank frame: the dark chassis and the light floor are both there.
    assert img.min() < 60 and img.max() > 180 and img.std() > 20


# ---------------------------------------------------------------- the hand's shape, overlays, text, video

import mujoco  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

from dynamoma.kinematics import RobotModel  # noqa: E402
from dynamoma.kinematics.rotations import matrix_to_pose9  # noqa: E402
from dynamoma.sim.depth import DEFAULT_GEOMGROUP  # noqa: E402
from dynamoma.sim.motion import sample_motion  # noqa: E402
from dynamoma.sim.render import (  # noqa: E402
    EpisodeView, VideoWriter, draw_prediction, draw_text, make_renderer, overview_option,
)
from dynamoma.sim.scenarios import preset  # noqa: E402
from dynamoma.sim.world import HAND_SHAPE_BODY, HAND_SHAPE_GROUP, World  # noqa: E402


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    mesh = tmp_path_factory.mktemp("mesh") / "box.stl"
    trimesh.creation.box(extents=[0.06, 0.06, 0.12]).export(mesh)
    w = World(RobotModel.shipped(), mesh, render_size=(128, 96))
    w.reset(w.robot.ready(), sample_motion(preset("handover_easy"), np.random.default_rng(0)))
    yield w
    w.close()


def _hand_geoms(world):
    m = world.model
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(HAND_SHAPE_BODY).id]


def test_the_hand_shape_is_visual_only_and_unseen_by_the_wrist_camera(world):
    m = world.model
    geoms = _hand_geoms(world)
    assert len(geoms) >= 6
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in geoms)
    assert all(m.geom_group[g] == HAND_SHAPE_GROUP for g in geoms)
    assert not DEFAULT_GEOMGROUP[HAND_SHAPE_GROUP]  # the wrist camera's groups
    assert m.body_mocapid[m.body(HAND_SHAPE_BODY).id] >= 0  # moved, not simulated
    # Put the shape right in front of the wrist camera: its depth and mask do not change.
    before = world.render_wrist()
    s = m.body_mocapid[m.body(HAND_SHAPE_BODY).id]
    saved = world.data.mocap_pos[s].copy()
    T_cam = world.site_pose("camera")
    world.data.mocap_pos[s] = T_cam[:3, 3] + 0.3 * T_cam[:3, 2]
    mujoco.mj_forward(m, world.data)
    after = world.render_wrist()
    assert np.array_equal(before.depth, after.depth) and np.array_equal(before.mask, after.mask)
    world.data.mocap_pos[s] = saved
    mujoco.mj_forward(m, world.data)
    gl_before = world.render_wrist(rgb=True, method="egl")
    world.data.mocap_pos[s] = T_cam[:3, 3] + 0.3 * T_cam[:3, 2]
    mujoco.mj_forward(m, world.data)
    gl_after = world.render_wrist(rgb=True, method="egl")
    assert np.array_equal(gl_before.depth, gl_after.depth) and np.array_equal(gl_before.rgb, gl_after.rgb)
    # ... while the third-person view, which draws its group, does.
    r = make_renderer(m, 160, 120)
    cam = mujoco.MjvCamera()
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = world.data.mocap_pos[s], 0.6, 90.0, -20.0
    r.update_scene(world.data, camera=cam)
    plain = r.render().copy()
    r.update_scene(world.data, camera=cam, scene_option=overview_option())
    shown = r.render().copy()
    r.close()
    assert np.abs(shown.astype(int) - plain.astype(int)).sum(axis=2).astype(bool).mean() > 0.05
    world.data.mocap_pos[s] = saved
    mujoco.mj_forward(m, world.data)


def test_the_hand_shape_holds_the_object_then_retreats(world):
    robot = world.robot
    world.reset(robot.ready(), sample_motion(preset("handover_easy"), np.random.default_rng(1)))
    s = world.model.body_mocapid[world.model.body(HAND_SHAPE_BODY).id]
    for _ in range(10):
        world.step(np.zeros(robot.nu), 0.085, 0.02)
        palm = world.data.mocap_pos[s].copy()
        lowest = world.object_points(500)[:, 2].min()
        c = world.object_center()
        # Under the object (its lowest point, within the weld's lag) ...
        assert np.linalg.norm(palm[:2] - c[:2]) < 0.01 and abs(palm[2] - lowest) < 0.01
        # ... the forearm (the frame's x axis) pointing away from the robot's base.
        x_axis = np.empty(9)
        mujoco.mju_quat2Mat(x_axis, world.data.mocap_quat[s])
        away = c[:2] - world.q()[:2]
        assert x_axis.reshape(3, 3)[:2, 0] @ away / np.linalg.norm(away) > 0.99
    world.release_object()
    start = palm
    for _ in range(60):
        world.step(np.zeros(robot.nu), 0.085, 0.02)
    moved = world.data.mocap_pos[s] - start
    assert np.linalg.norm(moved) == pytest.approx(0.45, abs=0.02)  # HAND_RETREAT_DISTANCE
    assert moved[2] < 0 and moved[:2] @ (start[:2] - world.q()[:2]) > 0  # away and down


def test_the_prediction_overlay_draws_into_the_scene(world):
    view = EpisodeView(world, 160, 120, shadows=False)
    T = world.object_pose()
    g = matrix_to_pose9(T)
    trajs = np.repeat(g[None, None], 3, axis=0).repeat(5, axis=1)
    trajs[:, :, 0] -= np.linspace(0.0, 0.3, 5)[None]  # toward the robot
    trajs[:, :, 1] += np.array([-0.1, 0.0, 0.1])[:, None] * np.linspace(0, 1, 5)[None]
    plain = view.render(overlay=False)
    view.reset()
    drawn = view.render(trajs, 1, g, g)
    assert view.renderer.scene.ngeom > 0
    assert np.abs(drawn.astype(int) - plain.astype(int)).sum(axis=2).astype(bool).sum() > 50
    r = make_renderer(world.model, 64, 48)
    r.update_scene(world.data)
    n0 = r.scene.ngeom
    # 2 thin lines of 4 segments, the selected tube (4) with 5 beads, 2 frames of 3 axes + a dot.
    assert draw_prediction(r.scene, trajs, 1, g, g) == 8 + 4 + 5 + 8
    assert r.scene.ngeom == n0 + 25
    assert draw_prediction(r.scene) == 0  # nothing predicted: nothing drawn
    r.close()
    view.close()


def test_text_and_video_writers(tmp_path):
    frame = np.full((120, 160, 3), 200, np.uint8)
    out = draw_text(frame.copy(), ["white", [("red ", (1.0, 0.0, 0.0)), ("green", (0, 255, 0))]])
    assert out.shape == frame.shape and (out != frame).any()
    assert (out[-20:] == frame[-20:]).all()  # a band at the top only
    frames = [np.full((48, 64, 3), 10 * k, np.uint8) for k in range(10)]
    import imageio.v2 as imageio

    for fmt, suffix, n in (("mp4", ".mp4", 10), ("gif", ".gif", 5)):
        w = VideoWriter(tmp_path / f"clip_{fmt}", fps=25, fmt=fmt)
        for f in frames:
            w.append(f)
        path = w.close()
        assert path.suffix == suffix and path.stat().st_size > 0
        assert len(imageio.mimread(path)) == n
    with pytest.raises(ValueError, match="fmt"):
        VideoWriter(tmp_path / "x", 25, fmt="avi")
