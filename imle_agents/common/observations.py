"""What users hand the agent, checked and shaped: observation spaces against the policy
alias (SB3's names), observations into batches and windows, demos against the spaces.

Every check names the problem and the fix; nothing here touches torch.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from imle_agents.common.policy import BOX_KEY, is_image
from imle_gym import demos as demo_store
from imle_gym import robomimic_tasks
from imle_gym.errors import InvalidInput, MissingKey

#: Policy aliases as in SB3: which kind of observation space each one takes.
POLICY_ALIASES = {"MlpPolicy": "vector", "CnnPolicy": "image", "MultiInputPolicy": "dict"}


def space_kind(space: spaces.Space) -> str:
    """``"vector"``, ``"image"`` or ``"dict"``; refuses spaces no policy takes."""
    if isinstance(space, spaces.Dict):
        for key, sub in space.spaces.items():
            if not (is_image(sub) or (isinstance(sub, spaces.Box) and len(sub.shape) == 1)):
                raise InvalidInput(f"Dict key {key!r} must be an image or a 1-D Box, got {sub}")
        return "dict"
    if is_image(space):
        return "image"
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return "vector"
    raise InvalidInput(f"unsupported observation space {space}: use a 1-D Box, an "
                       "(H, W, C) uint8 image Box, or a Dict of those")


def default_policy(space: spaces.Space) -> str:
    """The policy alias that takes ``space`` (for the CLI and benchmarks)."""
    return {v: k for k, v in POLICY_ALIASES.items()}[space_kind(space)]


def check_policy(policy: str, space: spaces.Space) -> None:
    if policy not in POLICY_ALIASES:
        raise InvalidInput(f"unknown policy {policy!r}; choose one of {list(POLICY_ALIASES)}")
    kind, actual = POLICY_ALIASES[policy], space_kind(space)
    if actual != kind:
        raise InvalidInput(f"{policy} expects {kind} observations but the space is {space}; "
                           f"use {default_policy(space)!r}")


def internal_spaces(space: spaces.Space) -> dict[str, spaces.Space]:
    """Observation spaces by the agent's internal key (a Box space is ``"obs"``)."""
    return dict(space.spaces) if isinstance(space, spaces.Dict) else {BOX_KEY: space}


def as_batch(obs_spaces: dict[str, spaces.Space], is_dict: bool,
             obs) -> tuple[dict[str, np.ndarray], bool]:
    """Observations keyed internally with a batch axis, and whether one was given."""
    if is_dict:
        if not isinstance(obs, dict):
            raise InvalidInput(f"expected a dict observation with keys {list(obs_spaces)}, "
                               f"got {type(obs).__name__}")
        missing = [k for k in obs_spaces if k not in obs]
        if missing:
            raise InvalidInput(f"observation lacks key(s) {missing}")
        raw = {k: np.asarray(obs[k]) for k in obs_spaces}
    else:
        raw = {BOX_KEY: np.asarray(obs)}
    batched = None
    for key, value in raw.items():
        shape = obs_spaces[key].shape
        if value.shape == shape:
            this = False
        elif value.shape[1:] == shape:
            this = True
        else:
            raise InvalidInput(f"observation {key!r} has shape {value.shape}; expected {shape} "
                               f"or a batch (n, *{shape})")
        if batched is not None and this != batched:
            raise InvalidInput("some observation keys are batched and others are not")
        batched = this
        if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
            raise InvalidInput(f"observation {key!r} holds NaN or inf")
    if not batched:
        raw = {k: v[None] for k, v in raw.items()}
    return raw, bool(batched)


def as_window(obs_spaces: dict[str, spaces.Space], obs_horizon: int,
              obs) -> dict[str, np.ndarray]:
    """One observation (repeated to T_o) or a window of T_o -> a batch of one window."""
    items = obs.items() if isinstance(obs, dict) else [(BOX_KEY, obs)]
    out = {}
    for key, value in items:
        if key not in obs_spaces:
            continue
        value, shape = np.asarray(value), obs_spaces[key].shape
        if value.shape == shape:
            value = np.repeat(value[None], obs_horizon, axis=0)
        elif value.shape != (obs_horizon, *shape):
            raise InvalidInput(f"observation {key!r} has shape {value.shape}; expected {shape} "
                               f"or a window ({obs_horizon}, *{shape})")
        out[key] = value[None]
    return out


def match_demo_keys(obs_spaces: dict[str, spaces.Space], action_space: spaces.Box,
                    demos: demo_store.DemoDataset, obs_key: str | None,
                    previous: dict[str, str]) -> dict[str, str]:
    """Internal observation key -> demo key, with shapes checked against the spaces."""
    ep = demos.episodes[0]
    if ep.actions.shape[1:] != action_space.shape:
        raise InvalidInput(f"demo actions have shape {ep.actions.shape[1:]} but the agent's "
                           f"action space has {action_space.shape}")
    keys = {}
    for key, space in obs_spaces.items():
        if key == BOX_KEY:
            candidates = ([obs_key] if obs_key else
                          [k for k, v in ep.obs.items() if v.shape[1:] == space.shape])
            if len(candidates) != 1:
                raise InvalidInput(
                    f"cannot tell which demo key holds the {space.shape} observation: "
                    f"candidates {candidates} among {demos.obs_keys}; pass obs_key=KEY "
                    "(imle train: --config obs_key=KEY)")
            keys[key] = candidates[0]
        else:
            keys[key] = key
        demo_key = keys[key]
        if demo_key not in ep.obs:
            raise MissingKey(f"demos have no observation key {demo_key!r}; they have "
                             f"{demos.obs_keys}")
        if ep.obs[demo_key].shape[1:] != space.shape:
            raise InvalidInput(f"demo observation {demo_key!r} has shape "
                               f"{ep.obs[demo_key].shape[1:]} but the space has {space.shape}")
    if previous and previous != keys:
        raise InvalidInput(f"these demos map to keys {keys}, the agent was trained on "
                           f"{previous}")
    return keys


def refuse_other_robomimic_task(agent_env: str | None, demos_env: str | None) -> None:
    """Demos of one robomimic task given to an agent of another: their observations can
    even share a shape (Can and Square both have 23 numbers), so the error names both
    tasks before any shape check could pass them or blame a key."""
    tasks = robomimic_tasks.TASKS
    if agent_env in tasks and demos_env in tasks and agent_env != demos_env:
        raise InvalidInput(f"these demos are of {demos_env}, and this agent acts in "
                           f"{agent_env}: train an agent of {demos_env} on them, or pass "
                           f"demos of {agent_env}")
