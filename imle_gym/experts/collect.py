"""Run a scripted expert in its env and record episodes, in parallel over processes."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from itertools import count
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import imle_gym
from imle_gym.demos.episode import Episode
from imle_gym.envs.protocol import recording_attrs, require_stateful
from imle_gym.errors import InvalidInput
from imle_gym.experts import make_expert


def obs_to_dict(obs, obs_type: str) -> dict[str, np.ndarray]:
    """Box observations go under their obs type's name, Dict observations per key."""
    return dict(obs) if isinstance(obs, dict) else {obs_type: obs}


def check_action_noise(action_noise: float) -> None:
    if not (np.isfinite(action_noise) and action_noise >= 0):
        raise InvalidInput(f"action_noise must be a finite standard deviation >= 0 (in "
                           f"the action's units), got {action_noise}")


def run_episode(env_id: str, seed: int, env_kwargs: dict[str, Any] | None = None,
                action_noise: float = 0.0) -> Episode:
    """One expert episode from ``reset(seed=seed)``, with obs, actions, rewards and states.

    ``action_noise`` > 0 records the expert as DART does (Laskey et al., 2017): the env
    executes the expert's action plus Gaussian noise of that standard deviation (in the
    action's own units, clipped to the action space), so the expert visits the states a
    cloned policy drifts into and shows how it recovers; ``actions`` holds the expert's
    clean action at every step (the label to learn), ``executed_actions`` what was sent.
    The noise is drawn from the episode seed, so a file is reproducible."""
    check_action_noise(action_noise)
    env_kwargs = dict(env_kwargs or {})
    obs_type = env_kwargs.get("obs_type", "state")
    env = imle_gym.make(env_id, **env_kwargs)
    expert = make_expert(env_id)
    sim = require_stateful(env, "collecting expert demos")
    obs, info = env.reset(seed=seed)
    expert.reset(seed=seed)
    extra = recording_attrs(env)
    noise = np.random.default_rng([int(seed), 0x4441_5254])  # "DART": not the env's stream
    low, high = env.action_space.low, env.action_space.high
    steps: list[tuple] = []
    terminated = truncated = False
    while not (terminated or truncated):
        state = sim.get_state()
        action = np.asarray(expert.act(sim.expert_state()), dtype=np.float32)
        executed = action
        if action_noise > 0:
            executed = np.clip(action + noise.normal(0.0, action_noise, action.shape),
                               low, high).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(executed)
        steps.append((obs_to_dict(obs, obs_type), action, reward, terminated, state,
                      executed))
        obs = next_obs
    env.close()
    obs_rows, actions, rewards, dones, states, executed = zip(*steps)
    return Episode.from_steps(
        list(obs_rows), actions, rewards, dones, list(states),
        attrs={"seed": int(seed), "expert": type(expert).__name__,
               "strategy": expert.strategy, "success": bool(info.get("is_success", False)),
               "max_reward": float(max(rewards)), **extra,
               **({"action_noise": float(action_noise)} if action_noise > 0 else {})},
        final_obs=obs_to_dict(obs, obs_type),
        executed_actions=list(executed) if action_noise > 0 else None)


def _job(args) -> Episode:
    return run_episode(*args)


def collect(
    env_id: str,
    n_episodes: int,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    only_success: bool = True,
    workers: int | None = None,
    progress_bar: bool = True,
    action_noise: float = 0.0,
) -> Iterator[Episode]:
    """Yield ``n_episodes`` expert episodes from seeds ``seed, seed+1, ...`` in seed order.

    With ``only_success`` a failed episode is skipped and the next seed is tried (its
    seed stays in the file, so the data set says which starts it covers).
    ``action_noise``: record with noise injected into what the expert executes (DART;
    see :func:`run_episode`).
    """
    check_action_noise(action_noise)
    if n_episodes < 1:
        raise InvalidInput(f"n_episodes must be at least 1, got {n_episodes}")
    make_expert(env_id)  # no expert, or a missing package: one error here, not per worker
    imle_gym.make(env_id, **(env_kwargs or {})).close()
    workers = workers or min(mp.cpu_count(), 8)
    seeds = ((env_id, s, env_kwargs, action_noise) for s in count(seed))
    bar = tqdm(total=n_episodes, desc=f"collect {env_id}", unit="ep", disable=not progress_bar)
    kept = tried = 0
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers) if workers > 1 else None
    try:
        results = pool.imap(_job, seeds) if pool else map(_job, seeds)
        for episode in results:
            tried += 1
            if only_success and not episode.success:
                bar.set_postfix(failed=tried - kept)
                if tried > 10 * n_episodes + 10:
                    raise RuntimeError(f"the expert failed {tried - kept} of {tried} episodes")
                continue
            kept += 1
            bar.update(1)
            yield episode
            if kept >= n_episodes:
                break
    finally:
        bar.close()
        if pool:
            pool.terminate()
