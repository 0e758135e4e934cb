"""Score an agent by rollouts over Gymnasium vector envs, as the field reports it.

The task score of an episode is its maximum reward (Push-T's coverage-based reward makes
that Diffusion Policy's metric); success is ``info["is_success"]`` at any step. Every
episode is seeded by itself (``seed, seed+1, ...``; 50 test seeds from 100000 by
default), so scores do not depend on the number of parallel envs, nor on whether they
step in this process or in worker processes (``async_envs=True``: Gymnasium's
``AsyncVectorEnv``, worth it where stepping or rendering the env costs more than the
policy, as for pixel observations).
"""

from __future__ import annotations

import functools
import multiprocessing
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import imle_gym
from imle_gym.errors import InvalidInput


@dataclass
class EvalResult:
    scores: np.ndarray  # max reward per episode
    successes: np.ndarray  # bool per episode
    lengths: np.ndarray  # steps per episode
    seeds: list[int]
    frames: list[list[np.ndarray]] = field(default_factory=list)  # per recorded episode
    returns: np.ndarray | None = None  # sum of rewards per episode (sparse-reward tasks)
    #: Per episode, the tasks done in order, for multi-task envs that report
    #: ``info["tasks_completed"]`` (Kitchen); None for the others.
    tasks: list[list[str]] | None = None

    @property
    def score(self) -> float:
        return float(np.mean(self.scores))

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes))

    def tasks_reached(self) -> dict[str, float]:
        """The field's Kitchen figures: ``p1``..``pK``, the fraction of episodes that
        complete at least k tasks (empty where the env reports no tasks)."""
        if not self.tasks:
            return {}
        done = np.array([len(t) for t in self.tasks])
        return {f"p{k}": float(np.mean(done >= k)) for k in range(1, max(done.max(), 1) + 1)}

    def task_orders(self) -> dict[str, int]:
        """How many episodes completed each order of tasks (all the tasks they did)."""
        orders: dict[str, int] = {}
        for t in self.tasks or []:
            if t:
                key = " > ".join(t)
                orders[key] = orders.get(key, 0) + 1
        return dict(sorted(orders.items(), key=lambda kv: -kv[1]))

    def as_dict(self) -> dict:
        return {"score": self.score, "success_rate": self.success_rate,
                "n_episodes": len(self.scores), "first_seed": self.seeds[0],
                "scores": self.scores.round(4).tolist(),
                "mean_length": float(np.mean(self.lengths)),
                **({} if self.returns is None else
                   {"mean_return": float(np.mean(self.returns))}),
                **({} if self.tasks is None else
                   {**self.tasks_reached(), "task_orders": self.task_orders(),
                    "tasks": self.tasks})}


def evaluate(
    agent,
    env_id: str | None = None,
    n_episodes: int = 50,
    seed: int = 100000,
    n_envs: int = 10,
    env_kwargs: dict | None = None,
    deterministic: bool = False,
    record_episodes: int = 0,
    progress_bar: bool = True,
    async_envs: bool = False,
) -> EvalResult:
    """Roll ``agent`` out for ``n_episodes`` seeded episodes; record the first few.

    :param env_id: defaults to the env the agent was trained for.
    :param record_episodes: how many of the first episodes to keep rendered frames of.
    :param async_envs: step the ``n_envs`` envs in worker processes (same results).
    """
    env_id = env_id or agent.env_id
    if env_id is None:
        raise InvalidInput("the agent knows no env id: pass env_id=...")
    kwargs = dict(agent.env_kwargs if env_kwargs is None else env_kwargs)
    if record_episodes:
        kwargs["render_mode"] = "rgb_array"
    n_envs = max(1, min(n_envs, n_episodes))
    make = functools.partial(imle_gym.make, env_id, **kwargs)
    if async_envs:
        # Workers come from a fresh server process, not a fork of this one: a fork of a
        # process that has rendered with EGL (MuJoCo) hangs in the child's renderer.
        methods = multiprocessing.get_all_start_methods()
        context = "forkserver" if "forkserver" in methods else "spawn"
        envs = gym.vector.AsyncVectorEnv([make] * n_envs, context=context)
    else:
        envs = gym.vector.SyncVectorEnv([make] * n_envs)
    max_steps = envs.get_attr("spec")[0].max_episode_steps or 1000
    scores, successes, lengths, frames, returns, tasks = [], [], [], [], [], []
    bar = tqdm(total=n_episodes, desc=f"eval {env_id}", unit="ep", disable=not progress_bar)
    try:
        for first in range(0, n_episodes, n_envs):
            count = min(n_envs, n_episodes - first)
            seeds = [seed + first + i for i in range(n_envs)]
            obs, _ = envs.reset(seed=seeds)
            state = None
            best = np.zeros(n_envs)
            total = np.zeros(n_envs)
            success = np.zeros(n_envs, dtype=bool)
            length = np.zeros(n_envs, dtype=int)
            done_tasks: list[list[str] | None] = [None] * n_envs
            running = np.ones(n_envs, dtype=bool)
            running[count:] = False  # spare envs of the last round are ignored
            record = [i for i in range(count) if first + i < record_episodes]
            clips = {i: [frame] for i, frame in _frames(envs, record).items()}
            start = np.ones(n_envs, dtype=bool)
            for _ in range(max_steps):
                actions, state = agent.predict(obs, state=state, episode_start=start,
                                               deterministic=deterministic)
                start[:] = False
                obs, rewards, terminated, truncated, infos = envs.step(actions)
                best = np.where(running, np.maximum(best, rewards), best)
                total += np.where(running, rewards, 0.0)
                if "is_success" in infos:
                    success |= running & np.asarray(infos["is_success"], dtype=bool)
                if "tasks_completed" in infos:
                    for i in np.flatnonzero(running):
                        done_tasks[i] = list(infos["tasks_completed"][i])
                length += running
                for i, frame in _frames(envs, [i for i in record if running[i]]).items():
                    clips[i].append(frame)
                running &= ~(terminated | truncated)
                if not running.any():
                    break
            scores += best[:count].tolist()
            returns += total[:count].tolist()
            successes += success[:count].tolist()
            lengths += length[:count].tolist()
            tasks += done_tasks[:count]
            frames += [clips[i] for i in record]
            bar.update(count)
    finally:
        bar.close()
        _close(envs)
    return EvalResult(np.array(scores), np.array(successes), np.array(lengths),
                      [seed + i for i in range(n_episodes)], frames, np.array(returns),
                      tasks if any(t is not None for t in tasks) else None)


def _close(envs) -> None:
    """Close the vector env; a worker process that is already gone (seen once on CI:
    a Kitchen worker's pipe reset at close, after every episode had been scored) is
    terminated instead of failing an evaluation whose results are all in hand."""
    try:
        envs.close()
    except (ConnectionResetError, BrokenPipeError, EOFError):
        for process in getattr(envs, "processes", []):
            if process.is_alive():
                process.terminate()
            process.join()


def _frames(envs, indices: list[int]) -> dict[int, np.ndarray]:
    """Rendered frames of the envs at ``indices`` (worker processes render their own,
    through the vector env's ``call``)."""
    if not indices:
        return {}
    if isinstance(envs, gym.vector.SyncVectorEnv):  # in process: render only those
        return {i: envs.envs[i].render() for i in indices}
    frames = envs.call("render")
    return {i: frames[i] for i in indices}
