"""The simulated world: shelf, objects, tool, arm model and camera (PyBullet)."""

# First: ``bullet`` imports PyBullet with its build-time banner silenced, before any module here
# imports it.
from toolgrasp_cli.world import bullet as bullet
