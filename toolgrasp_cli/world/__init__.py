"""The simulated world: shelf, objects, tool, arm model and camera (PyBullet)."""

from toolgrasp_cli.world.bullet import _quiet_stdout

with _quiet_stdout():  # PyBullet prints its build time on import; keep stdout for results
    import pybullet  # noqa: F401
