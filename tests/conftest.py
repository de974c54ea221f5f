import os

# Offscreen rendering, if a test renders, must not need a display.
os.environ.setdefault("MUJOCO_GL", "egl")
