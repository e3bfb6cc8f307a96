"""The shared antipodal / collision check."""

import numpy as np
import pytest

from dynamoma.perception.annotations import sample_surface
from dynamoma.perception.gripper import (
    GraspCheckConfig,
    GripperGeometry,
    evaluate_grasps,
    force_closure_mu,
    grasp_frames,
    mu_to_score,
    points_in_gripper,
)


def test_force_closure_mu_of_antipodal_tilted_and_opposed_contacts():
    pl, pr = np.array([0, 0.02, 0]), np.array([0, -0.02, 0])
    y = np.array([0, 1.0, 0])
    assert force_closure_mu(pl, y, pr, -y) == pytest.approx(0.0, abs=1e-12)
    tilt = np.array([np.sin(np.radians(30)), np.cos(np.radians(30)), 0])
    assert force_closure_mu(pl, tilt, pr, -y) == pytest.approx(np.tan(np.radians(30)))
    assert np.isinf(force_closure_mu(pl, np.array([1.0, 0, 0]), pr, -y))
    assert np.isinf(force_closure_mu(pl, y, pl, -y))  # coincident contacts
    assert mu_to_score(0.0, 0.5) == 1.0 and mu_to_score(0.5, 0.5) == pytest.approx(0.1)


def test_geometry_rejects_inconsistent_boxes():
    with pytest.raises(ValueError):
        GripperGeometry(max_width=-0.01)
    with pytest.raises(ValueError):
        GripperGeometry(pad_z=(-0.05, 0.0))  # pads outside the finger
    with pytest.raises(ValueError):
        GraspCheckConfig(clearance=0.001, collision_margin=0.002)


def _box_cloud(box_mesh, n=20000):
    return sample_surface(box_mesh, n, np.random.default_rng(1))


def test_box_grasped_across_its_thin_side_is_valid_and_exact(box_mesh):
    P, N = _box_cloud(box_mesh)
    # Approach down -z onto the top face (z = +0.06), closing along x (5 cm side).
    R = grasp_frames(np.array([[0, 0, -1.0]]), np.array([[1.0, 0, 0]]))
    c = np.array([[0.004, 0.0, 0.05]])  # off-centre along x: re-centred by the check
    ev = evaluate_grasps(R, c, P, N)
    assert ev.valid[0] and not ev.collision[0]
    assert ev.widths[0] == pytest.approx(0.05, abs=1e-3)
    assert ev.transforms[0, 0, 3] == pytest.approx(0.0, abs=1e-3)
    assert ev.mu[0] < 0.05 and ev.scores[0] > 0.9
    # Same grasp pushed 9 cm deep: the palm (z < -0.035) hits the top face.
    deep = evaluate_grasps(R, c - np.array([0, 0, 0.09]), P, N)
    assert deep.collision[0] and not deep.valid[0]
    # Closing along the 12 cm side: wider than the opening.
    long = evaluate_grasps(grasp_frames(np.array([[1.0, 0, 0]]), np.array([[0, 0, 1.0]])), np.zeros((1, 3)), P, N)
    assert not long.checks["width"][0] and not long.valid[0]
    # Fingertips (z = +0.015) 2.5 cm above the top face: nothing between the pads.
    above = evaluate_grasps(R, np.array([[0.0, 0.0, 0.09]]), P, N)
    assert not above.valid[0]


def test_collision_flag_agrees_with_reference_box_test(box_mesh):
    P, N = _box_cloud(box_mesh, 8000)
    rng = np.random.default_rng(3)
    n = 300
    a = rng.normal(size=(n, 3))
    y = rng.normal(size=(n, 3))
    R = grasp_frames(a, y)
    c = rng.uniform(-0.06, 0.06, size=(n, 3))
    g, cfg = GripperGeometry(), GraspCheckConfig()
    ev = evaluate_grasps(R, c, P, N, geometry=g, config=cfg)
    reached = ev.checks["closing_points"] & ev.checks["width"] & ev.checks["recenter"]
    assert reached.sum() > 20
    for i in np.nonzero(reached)[0]:
        inside = points_in_gripper(P, ev.transforms[i], ev.open_widths[i], g, margin=cfg.collision_margin)
        assert ev.collision[i] == bool(np.any(inside)), i


@pytest.mark.parametrize("tilt_deg,valid", [(0.0, True), (20.0, True), (30.0, False), (60.0, False)])
def test_friction_cone_decides_validity(tilt_deg, valid):
    # Two 1 cm pads of points at y = +-2 cm; the left patch's normals tilted by tilt_deg.
    g = np.linspace(-0.005, 0.005, 6)
    gx, gz = np.meshgrid(g, g)
    left = np.c_[gx.ravel(), np.full(gx.size, 0.02), gz.ravel()]
    right = left * [1, -1, 1]
    t = np.radians(tilt_deg)
    N = np.r_[np.tile([np.sin(t), np.cos(t), 0.0], (len(left), 1)), np.tile([0.0, -1.0, 0.0], (len(right), 1))]
    ev = evaluate_grasps(np.eye(3)[None], np.zeros((1, 3)), np.r_[left, right], N)
    assert ev.geometric_ok[0] and not ev.collision[0]
    assert ev.mu[0] == pytest.approx(np.tan(t), abs=1e-9)
    assert ev.valid[0] == valid
    assert ev.scores[0] == (pytest.approx(1 - 0.9 * np.tan(t) / 0.5) if valid else 0.0)
