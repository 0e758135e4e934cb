"""Fine-tuning methods: each is one :class:`Method` object in one module of this
package, registered by :func:`register` when the package loads its modules. A method
says everything ``finetune``, ``SteeredAgent`` and ``imle finetune`` need from it: the
env wrapper that turns the frozen agent into an RL problem, the SB3 algorithms its
action space takes (the first is the default), the base policy's action for the warm
start, env steps per wrapper step, how a trained model plans with the agent, and its
defaults. Adding a method is one new module here (and its test); nothing else changes.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from imle_gym.errors import InvalidInput


@dataclass(frozen=True)
class Method:
    """One way of steering a frozen agent with an SB3 model (override what differs)."""

    name: str
    #: One line for ``imle finetune --help``.
    help: str
    #: SB3 algorithms the wrapper's action space takes; the first is the default.
    algorithms: tuple[str, ...]
    #: Default discount per wrapper step.
    gamma: float = 0.97
    #: The RL action is an index into a codebook of prior latents (a Discrete space).
    uses_codebook: bool = False
    #: The model acts at every env step beside the agent (else once per chunk).
    per_env_step: bool = False
    #: A wrapper step's length in env steps varies (an episode): SB3's budget is sized
    #: from the warm start's mean.
    step_length_varies: bool = False
    #: Defaults of ``finetune`` settings that differ for this method.
    defaults: dict[str, Any] = field(default_factory=dict)

    def wrap(self, env: gym.Env, agent, settings) -> gym.Env:
        """The env the SB3 model learns in (``settings``: a ``FinetuneConfig``)."""
        raise NotImplementedError

    def env_steps_per_step(self, agent, time_limit: int | None) -> int:
        """Planned env steps per wrapper step (sizes SB3's ``total_timesteps``)."""
        return 1 if self.per_env_step else agent.config.action_horizon

    def vec_env(self, agent, settings):
        """A VecEnv this method builds itself for training (one batched base policy over
        every env, say); None: one :meth:`wrap` per env, in processes if ``n_envs > 1``."""
        return None

    def warm_action(self, rng: np.random.Generator, space, n: int, settings) -> np.ndarray:
        """``n`` actions of the base policy in the wrapper's action space (warm start)."""
        if self.uses_codebook:
            return rng.integers(space.n, size=n)
        return np.zeros((n, *space.shape), np.float32)

    def sb3_options(self, algo: str, n_envs: int) -> dict[str, Any]:
        """Options of the SB3 model that this method sets beyond the common ones."""
        return {}

    def plan(self, steered, envs: list, need: list[int], deterministic: bool) -> list:
        """Chunk methods: the executed actions of each env in ``need`` (one batched
        prediction of ``steered.model``; ``envs[i].runner`` holds env i's window)."""
        raise NotImplementedError

    def step_actions(self, steered, ctx: dict, obs: list, batch, starts: np.ndarray,
                     deterministic: bool) -> np.ndarray:
        """Per-env-step methods: this step's actions of every env."""
        raise NotImplementedError


_REGISTRY: dict[str, Method] = {}
_LOADED: list[bool] = []


def register(method: Method) -> Method:
    if method.name in _REGISTRY:
        raise ValueError(f"fine-tuning method {method.name!r} is registered twice")
    _REGISTRY[method.name] = method
    return method


def _load_all() -> None:
    """Import every module of this package once (each registers its method)."""
    if not _LOADED:
        for module in sorted(m.name for m in pkgutil.iter_modules(__path__)):
            importlib.import_module(f"{__name__}.{module}")
        _LOADED.append(True)


def names() -> list[str]:
    """Every method's name, in the order ``imle finetune --help`` lists them."""
    _load_all()
    return sorted(_REGISTRY, key=lambda n: (_REGISTRY[n].per_env_step, n != "latent", n))


def get(name: str) -> Method:
    _load_all()
    if name not in _REGISTRY:
        raise InvalidInput(f"unknown fine-tuning method {name!r}; choose one of {names()}")
    return _REGISTRY[name]


def stacked(rl_obs: list):
    """RL observations of several envs as one SB3 batch (arrays, or dicts of arrays)."""
    if isinstance(rl_obs[0], dict):
        return {k: np.stack([o[k] for o in rl_obs]) for k in rl_obs[0]}
    return np.stack(rl_obs)


def codebook_index(action) -> int:
    return int(np.ravel(action)[0])
