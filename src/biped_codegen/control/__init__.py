"""Trajectory-free NMPC: three small problems in series (stance, swing, torso) or one."""

from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.series import Controller

__all__ = ["Controller", "ControllerConfig"]
