"""Collision parts: shipped for every benchmark object, validated, cached, used by the world."""

import numpy as np
import pytest

from dynamoma.perception.objects import benchmark_objects
from dynamoma.sim import collision
from dynamoma.sim.collision import collision_parts, parts_path


def test_every_benchmark_object_ships_its_parts():
    missing = [n for n in benchmark_objects("train") + benchmark_objects("test") if not parts_path(n).is_file()]
    assert not missing, f"run `dynamoma build-collision` for {missing}"


def test_parts_are_convex_sets_inside_the_mesh_bounds():
    from dynamoma.perception.objects import load_mesh

    parts = collision_parts("025_mug")
    lo, hi = load_mesh("025_mug").bounds
    assert 2 <= len(parts) <= collision.COACD_PARAMS["max_convex_hull"]
    for V in parts:
        assert V.shape[1] == 3 and 4 <= len(V) <= collision.COACD_PARAMS["max_ch_vertex"] + 4
        assert (V >= lo - 0.01).all() and (V <= hi + 0.01).all()


def test_a_corrupt_cached_file_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("DYNAMOMA_CACHE", str(tmp_path))
    monkeypatch.setattr(collision, "SHIPPED_DIR", tmp_path / "none")  # force the cache path
    path = parts_path("055_baseball", collision.cache_dir())
    path.parent.mkdir(parents=True)
    np.savez(path, vertices=np.full((5, 3), np.nan), counts=np.array([5]))
    with pytest.raises(FileNotFoundError, match="build-collision"):
        collision_parts("055_baseball", build=False)
    parts = collision_parts("055_baseball")  # the corrupt file is replaced
    assert parts and all(np.isfinite(V).all() for V in parts)
    assert np.isfinite(np.load(path)["vertices"]).all()


def test_the_world_collides_through_the_parts_and_sees_the_mesh():
    import mujoco

    from dynamoma.kinematics.robot import RobotModel
    from dynamoma.perception.objects import get_object
    from dynamoma.sim.world import COLLISION_GROUP, World

    robot = RobotModel.shipped()
    parts = collision_parts("025_mug")
    w = World(robot, get_object("025_mug").mesh_path, collision_parts=parts)
    m = w.model
    body = m.body("object").id
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
    visual = m.geom("object_geom").id
    assert m.geom_contype[visual] == 0 and m.geom_conaffinity[visual] == 0 and m.body_mass[body] > 0
    hulls = [g for g in geoms if g != visual]
    assert len(hulls) == len(parts)
    assert all(m.geom_group[g] == COLLISION_GROUP and m.geom_contype[g] for g in hulls)
    assert m.geom_type[visual] == mujoco.mjtGeom.mjGEOM_MESH
    with pytest.raises(ValueError, match="collision part 0"):
        World(robot, get_object("025_mug").mesh_path, collision_parts=[np.zeros((3, 3))])
