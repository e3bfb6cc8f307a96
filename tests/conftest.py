import os

# Headless rendering on CPU machines (Mesa EGL); must be set before MuJoCo creates a context.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
