"""What our experts, exact replay and the sim robot driver need from an env beyond
Gymnasium's API, named once.

Every ``imle/`` simulated env (Push-T, UR3, the robomimic tasks) provides it; an env of
your own that does can be collected from, replayed and served the same way. Restoring a
state is a ``reset`` option in every env, Gymnasium's place for reset-time choices:
``env.reset(options={"reset_to_state": env.unwrapped.get_state()})``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

RESET_TO_STATE = "reset_to_state"  # the reset option that restores a get_state() row


@runtime_checkable
class StatefulEnv(Protocol):
    """The extras of a simulated env, on its ``unwrapped`` object."""

    def get_state(self) -> np.ndarray:
        """The full simulator state as a flat row (what demo files store as ``states``)."""

    def expert_state(self) -> Any:
        """The privileged state a scripted expert acts on (poses the policy does not see)."""

    def hold_action(self) -> np.ndarray:
        """The action that keeps the robot where it is now."""


def require_stateful(env, purpose: str) -> StatefulEnv:
    """``env.unwrapped`` if it provides :class:`StatefulEnv`, else a clear error."""
    from imle_gym.errors import InvalidInput

    inner = env.unwrapped
    if not isinstance(inner, StatefulEnv):
        missing = [m for m in ("get_state", "expert_state", "hold_action")
                   if not callable(getattr(inner, m, None))]
        raise InvalidInput(f"{purpose} needs an env with {missing} (imle_gym.envs.protocol."
                           f"StatefulEnv); {type(inner).__name__} has none of them")
    return inner


def recording_attrs(env) -> dict[str, Any]:
    """Per-episode attributes a demo file should keep, from the optional
    ``env.unwrapped.recording_attrs()`` (the robomimic tasks: the episode's ``model_file``,
    as robomimic's datasets store it); empty for envs without it."""
    method = getattr(env.unwrapped, "recording_attrs", None)
    return dict(method()) if callable(method) else {}
