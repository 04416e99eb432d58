"""The simulated world: shelf, objects, tool, arm model and camera (PyBullet)."""

from toolgrasp_cli.world.bullet import quiet_import

with quiet_import():  # PyBullet prints its build time (to stderr) on import; keep output clean
    import pybullet  # noqa: F401
