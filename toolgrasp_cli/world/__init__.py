"""The simulated world: shelf, objects, tool, arm model and camera (PyBullet)."""
