"""robomimic's robosuite settings, and the conversion of pre-1.5 files to robosuite 1.5.

robomimic's published files (and files recorded with robosuite <= 1.4) carry the arm
controller as a *part* config, ``{"type": "OSC_POSE", "damping": 1, "control_delta":
true, ...}``. robosuite 1.5 wants a *composite* config (``{"type": "BASIC", "body_parts":
{"right": {...}}}``) and fails on the old one with "OSC_POSE controller is specified, but
not imported or loaded" (robomimic issues #259, #283). :func:`convert_controller_config`
rewrites it, keeping its meaning: renamed keys, and deltas read in the world frame as
robosuite 1.4 did (1.5 defaults to the robot's base frame, which differs for the rotated
second arm of Transport). No robosuite import here, so the conversion is testable without it.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

from imle_gym.errors import InvalidConfig, InvalidInput
from imle_gym.robomimic_tasks import (  # noqa: F401  - the settings live beside the tasks
    ENV_CONFIGURATIONS,
    ROBOMIMIC_DEFAULTS,
    ROBOMIMIC_OSC_POSE,
)

#: Part-controller types of robosuite <= 1.4 (a config with one of these is old-format).
PART_TYPES = ("OSC_POSE", "OSC_POSITION", "IK_POSE", "JOINT_POSITION", "JOINT_VELOCITY",
              "JOINT_TORQUE")
_RENAMED = {"damping": "damping_ratio", "damping_limits": "damping_ratio_limits"}
#: robosuite arguments this package sets itself (rendering, cameras, episode length).
OWNED_BY_ENV = ("has_renderer", "has_offscreen_renderer", "use_camera_obs", "use_object_obs",
                "camera_names", "camera_heights", "camera_widths", "camera_depths",
                "camera_segmentations", "render_camera", "render_gpu_device_id", "renderer",
                "renderer_config", "ignore_done", "horizon", "hard_reset")


def is_old_controller_config(config: dict[str, Any]) -> bool:
    return "body_parts" not in config and config.get("type") in PART_TYPES


def convert_controller_config(config: dict[str, Any]) -> dict[str, Any]:
    """A robosuite-1.5 composite config equivalent to ``config`` (returned as is if new)."""
    if not isinstance(config, dict):
        raise InvalidConfig(f"controller_configs must be a dict, got {type(config).__name__}")
    if "body_parts" in config:
        return copy.deepcopy(config)
    if not is_old_controller_config(config):
        raise InvalidInput(f"unknown controller config type {config.get('type')!r}: expected a "
                           f"robosuite 1.5 composite config or one of {PART_TYPES}")
    part = {_RENAMED.get(k, k): copy.deepcopy(v) for k, v in config.items()}
    delta = part.pop("control_delta", True)
    part.setdefault("input_type", "delta" if delta else "absolute")
    part.setdefault("input_ref_frame", "world")
    part.setdefault("gripper", {"type": "GRIP"})
    return {"type": "BASIC", "body_parts": {"right": part}}


def robosuite_kwargs(file_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """robosuite 1.5 keyword arguments from a demo file's ``env_kwargs`` (or robomimic's
    defaults): controller converted, renamed arm configuration, and the rendering and
    episode keys this package owns removed."""
    kwargs = {**ROBOMIMIC_DEFAULTS, "controller_configs": ROBOMIMIC_OSC_POSE,
              **copy.deepcopy(file_kwargs or {})}
    kwargs = {k: v for k, v in kwargs.items() if k not in OWNED_BY_ENV}
    controller = kwargs["controller_configs"]
    if isinstance(controller, list):  # one per robot (two-arm tasks)
        kwargs["controller_configs"] = [convert_controller_config(c) for c in controller]
    else:
        kwargs["controller_configs"] = convert_controller_config(controller)
    configuration = kwargs.get("env_configuration")
    if configuration in ENV_CONFIGURATIONS:
        kwargs["env_configuration"] = ENV_CONFIGURATIONS[configuration]
    return kwargs


def drop_unknown(kwargs: dict[str, Any], accepted: set[str], where: str) -> dict[str, Any]:
    """Drop (with a warning naming them) arguments that ``where`` does not take."""
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        warnings.warn(f"{where} takes no argument(s) {unknown} (from an older robosuite?); "
                      "ignoring them", stacklevel=3)
    return {k: v for k, v in kwargs.items() if k in accepted}
