"""Object registry and train / test split."""

import numpy as np
import pytest

from dynamoma.perception import objects


def test_registry_lists_the_78_ycb_meshes_with_paths():
    names = objects.object_names()
    assert len(names) == 78
    assert names == sorted(names)
    for n in names:
        info = objects.get_object(n)
        assert info.mesh_path.is_file() and info.mesh_path.suffix == ".stl"
        assert info.scale == 1.0
        assert info.family == n[:3]


def test_split_is_disjoint_complete_and_keeps_families_together():
    train, test = set(objects.split_names("train")), set(objects.split_names("test"))
    assert train.isdisjoint(test)
    assert train | test == set(objects.object_names())
    assert {n[:3] for n in train}.isdisjoint({n[:3] for n in test})
    assert {n[:3] for n in test} == set(objects.TEST_FAMILIES)
    assert "025_mug" in test and "065-a_cups" in train
    assert all(n.startswith("072") for n in test if "airplane" in n) and len([n for n in test if "airplane" in n]) == 5


def test_benchmark_splits_drop_ungraspable_objects():
    for split in ("train", "test"):
        bench = objects.benchmark_objects(split)
        assert set(bench) == set(objects.split_names(split)) - set(objects.UNGRASPABLE)
    assert objects.UNGRASPABLE <= set(objects.object_names())
    assert "053_mini_soccer_ball" in objects.UNGRASPABLE  # 12.8 cm ball, opening 8.5 cm


def test_short_names_resolve_and_unknown_names_suggest_close_matches():
    assert objects.resolve_name("mug") == "025_mug"
    assert objects.resolve_name("025_mug") == "025_mug"
    with pytest.raises(KeyError, match="025_mug"):
        objects.get_object("mugg")
    with pytest.raises(KeyError, match="unknown object"):
        objects.get_object("definitely_not_an_object")
    with pytest.raises(KeyError, match="ambiguous"):
        objects.resolve_name("cups")  # 065-a .. 065-j
    with pytest.raises(ValueError):
        objects.object_names("validation")


def test_one_real_mesh_loads_in_metres():
    mesh = objects.load_mesh("062_dice")  # the only test that reads a YCB mesh (small, fast)
    assert len(mesh.faces) == 16384
    assert np.allclose(mesh.extents, 0.017, atol=0.002)
