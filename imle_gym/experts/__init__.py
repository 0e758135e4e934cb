"""Scripted demonstrators, one per task, multi-modal on purpose.

An expert has ``reset(seed)``, ``act(state) -> action`` (it reads the full simulator
state, which is privileged information a policy never sees) and ``strategy`` (the mode
it chose for the episode, recorded in the demo's attributes).
"""

from __future__ import annotations

import importlib

#: env id -> "module:Class" of its expert.
EXPERTS = {
    "imle/PushT-v0": "imle_gym.experts.pusht_expert:PushTExpert",
    "imle/UR3BlockPush-v0": "imle_gym.experts.ur3_expert:UR3BlockPushExpert",
}


def make_expert(env_id: str):
    """The scripted expert for ``env_id``; a clear error where none exists."""
    if env_id not in EXPERTS:
        raise KeyError(
            f"no scripted expert for {env_id!r}; experts exist for {sorted(EXPERTS)}. "
            "Record demos by teleoperation or load a file you have instead."
        )
    module, cls = EXPERTS[env_id].split(":")
    return getattr(importlib.import_module(module), cls)()
