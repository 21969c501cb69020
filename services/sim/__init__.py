"""The simulator of one cell: MuJoCo physics playing the robot hardware (``python -m services.sim``)."""

import os

# MuJoCo picks its OpenGL backend when it is first imported: the sim is headless, so EGL unless the
# caller chose otherwise (MUJOCO_GL=osmesa, or =disable to force the ray-cast camera).
os.environ.setdefault("MUJOCO_GL", "egl")
