"""Simulator: synthetic laps with exact ground truth from any map (issue 3).

``simulate(map_path, out, ...)`` drives a route of the map (:mod:`.motion`), renders what the forward
camera sees of a textured flat world painted from the map (:mod:`.world`, :mod:`.render`) under a
conditions preset (:mod:`.conditions`), optionally hands the localizer an imprecise copy of the map
(:mod:`.imprecise`), and writes a SPEC recording folder.
"""
from .conditions import PRESETS, Conditions, get_conditions
from .motion import MotionConfig
from .simulate import DEFAULT_CAMERA, clear_world_cache, simulate

__all__ = ["DEFAULT_CAMERA", "PRESETS", "Conditions", "MotionConfig", "clear_world_cache", "get_conditions", "simulate"]
