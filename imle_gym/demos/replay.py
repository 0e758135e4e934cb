"""Replay a recorded demo in its env and measure how faithfully it reproduces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imle_gym.demos.dataset import DemoDataset
from imle_gym.envs.protocol import RESET_TO_STATE, require_stateful


@dataclass
class ReplayReport:
    demo: str
    steps: int
    max_state_error: float  # largest |replayed - recorded| over state entries and steps
    recorded_success: bool | None
    replayed_success: bool
    frames: list[np.ndarray]


def replay(demos: DemoDataset, index: int = 0, render: bool = False) -> ReplayReport:
    """Restore the demo's first state (and, for robomimic files, its model), play the
    actions it executed (:attr:`Episode.played_actions`), and compare states step by step."""
    episode = demos[index]
    if episode.states is None:
        raise ValueError(f"{episode.name} has no 'states', so it cannot be replayed exactly")
    env = demos.make_env(render_mode="rgb_array" if render else None)
    sim = require_stateful(env, "exact replay")
    options = {RESET_TO_STATE: episode.states[0]}
    if demos.is_robosuite and "model_file" in episode.attrs:
        options["model_file"] = episode.attrs["model_file"]  # robomimic: the demo's own model
    try:
        env.reset(options=options)
        frames = [env.render()] if render else []
        errors, success = [], False
        for t, action in enumerate(episode.played_actions):
            errors.append(np.abs(sim.get_state() - episode.states[t]).max())
            _, _, terminated, _, info = env.step(action)
            success = success or bool(info.get("is_success", False))
            if render:
                frames.append(env.render())
            if terminated:
                break
    finally:
        env.close()
    return ReplayReport(episode.name, len(errors), float(max(errors)), episode.success,
                        success, frames)
