import os

import pytest

# Headless rendering on CPU machines (Mesa EGL); must be set before MuJoCo creates a context.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


@pytest.fixture(scope="module")
def local_ray():
    """A fresh local Ray instance with two worker CPUs for one test module, shut down after
    it; the tests that use it are skipped where Ray (the ``cluster`` extra) is missing."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (optional extra: pip install -e '.[cluster]')")
    if ray.is_initialized():
        ray.shutdown()
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=128 * 1024**2,
             log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
