"""The grasp evaluator's parameters: :class:`GraspParams` is the ``[grasping]`` section of
``configs/world.toml`` (:class:`toolgrasp_cli.config.GraspingConfig`, each field with its
default and why), so that every number lives in the config files."""

from __future__ import annotations

from toolgrasp_cli.config import GraspingConfig

GraspParams = GraspingConfig
"""The name the grasping modules use for the ``[grasping]`` config."""

__all__ = ["GraspParams"]
