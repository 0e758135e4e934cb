"""Scripted demonstrators, one per task, multi-modal on purpose.

An expert has ``reset(seed)``, ``act(state) -> action`` (it reads the full simulator
state, which is privileged information a policy never sees) and ``strategy`` (the mode
it chose for the episode, recorded in the demo's attributes).
"""

from __future__ import annotations

import importlib

from imle_gym.errors import MissingKey

#: env id -> "module:Class" of its expert.
EXPERTS = {
    "imle/PushT-v0": "imle_gym.experts.pusht_expert:PushTExpert",
    "imle/UR3BlockPush-v0": "imle_gym.experts.ur3_expert:UR3BlockPushExpert",
    "imle/Lift-v0": "imle_gym.experts.robomimic_experts:LiftExpert",
    "imle/Can-v0": "imle_gym.experts.robomimic_experts:CanExpert",
    "imle/Square-v0": "imle_gym.experts.robomimic_experts:SquareExpert",
    "imle/ToolHang-v0": "imle_gym.experts.toolhang_expert:ToolHangExpert",
    "imle/Transport-v0": "imle_gym.experts.transport_expert:TransportExpert",
    "imle/Kitchen-v0": "imle_gym.experts.kitchen_expert:KitchenExpert",
}


def make_expert(env_id: str):
    """The scripted expert for ``env_id``; a clear error where none exists."""
    if env_id not in EXPERTS:
        hint = ("Record demos by teleoperation or load a file you have instead (imle "
                "train --demos FILE takes robomimic's, LeRobot's and Minari's own files).")
        raise MissingKey(
            f"no scripted expert for {env_id!r}; experts exist for {sorted(EXPERTS)}. {hint}"
        )
    module, cls = EXPERTS[env_id].split(":")
    return getattr(importlib.import_module(module), cls)()
