"""``SteeredAgent``: a frozen agent and the Stable-Baselines3 model that steers it (its
latent, or a residual on its actions), behind the same ``predict`` / ``save`` / ``load``
API as :class:`~imle_agents.IMLEAgent`, so that ``evaluate``, ``imle eval`` and SB3's
``evaluate_policy`` take it as they take any agent.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from collections import deque
from pathlib import Path

import numpy as np
from gymnasium import spaces

from imle_agents.common import observations as inputs
from imle_agents.common.context import next_actions
from imle_agents.common.registry import register_agent
from imle_agents.finetune import methods
from imle_agents.finetune.latent import ChunkRunner, frozen_policy
from imle_agents.finetune.residual import BaseActor
from imle_gym.errors import InvalidInput
from imle_gym.files import written_atomically


def sb3_algorithms() -> dict[str, type]:
    try:
        from stable_baselines3 import DQN, PPO, SAC, TD3
    except ImportError as err:
        raise ImportError("fine-tuning needs Stable-Baselines3: pip install "
                          "'imle-policy[rl]'") from err
    from imle_agents.finetune.dsrl import NoiseAliasedSAC

    # sac-na: SAC with DSRL-NA's critic on executed chunks (imle_agents/finetune/dsrl.py).
    return {"sac": SAC, "td3": TD3, "ppo": PPO, "dqn": DQN, "sac-na": NoiseAliasedSAC}


class _Rollout:
    """One env index's state in ``SteeredAgent.predict``."""

    def __init__(self, runner: ChunkRunner | None) -> None:
        self.runner, self.queue, self.started = runner, deque(), False
        self.latent = None  # method "episode": the latent held since the episode began


@register_agent("steered")
class SteeredAgent:
    """``agent`` (frozen) steered by ``model`` (an SB3 SAC, TD3, PPO or DQN).

    :param method: a method of :mod:`imle_agents.finetune.methods`: ``"latent"`` (the
        model picks each chunk's latent), ``"codebook"`` (it picks the index of one of
        ``codebook``'s latents), ``"episode"`` (it picks one at the episode's first step,
        held to its end), ``"residual"`` (it adds ``scale`` x half-range at most to each
        action) or ``"chunk-residual"`` (the same on each chunk of the zero latent).
    :param codebook: (n_latents, T_p * A) latents, for the codebook methods.
    """

    def __init__(self, agent, model, method: str = "latent", latent_bound: float = 1.5,
                 scale: float = 0.1, ddim_steps: int = 10,
                 codebook: np.ndarray | None = None) -> None:
        self.spec = methods.get(method)
        if self.spec.uses_codebook != (codebook is not None):
            raise InvalidInput(f"pass codebook= exactly when method is one of "
                               f"{[n for n in methods.names() if methods.get(n).uses_codebook]}"
                               " (the latents the model's indices pick, "
                               "CodebookSteeringEnv.codebook)")
        self.codebook = None if codebook is None else np.asarray(codebook, np.float32)
        self.agent, self.model, self.method = agent, model, method
        self.latent_bound, self.scale, self.ddim_steps = latent_bound, scale, ddim_steps
        self.env_id, self.env_kwargs = agent.env_id, agent.env_kwargs
        self.observation_space, self.action_space = agent.observation_space, agent.action_space
        per_step = self.spec.per_env_step
        self._policy = None if per_step else frozen_policy(agent, ddim_steps)
        #: The base agent acting beside the model, for the per-env-step methods.
        self.actor = BaseActor(agent) if per_step else None
        self._context = None

    def reset(self) -> None:
        self._context = None

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        """``(action, state)`` by SB3's rules, as :meth:`IMLEAgent.predict`."""
        is_dict = isinstance(self.observation_space, spaces.Dict)
        raw, batched = inputs.as_batch(inputs.internal_spaces(self.observation_space),
                                       is_dict, observation)
        n = len(next(iter(raw.values())))
        ctx = state if state is not None else self._context
        if not isinstance(ctx, dict) or len(ctx["envs"]) != n:
            ctx = {"envs": [self._fresh() for _ in range(n)],
                   "base": self.agent.new_context(n, deterministic=True)}
        starts = np.zeros(n, bool) if episode_start is None else \
            np.asarray(episode_start, bool).reshape(-1)
        for i in np.flatnonzero(starts):
            ctx["envs"][i] = self._fresh()
        obs = [({k: v[i] for k, v in raw.items()} if is_dict else raw["obs"][i])
               for i in range(n)]
        if self.spec.per_env_step:
            actions = self.spec.step_actions(self, ctx, obs, raw if is_dict else raw["obs"],
                                             starts, deterministic)
        else:
            actions = self._chunk_actions(ctx, obs, deterministic)
        if state is None:
            self._context = ctx
        return (actions if batched else actions[0]), ctx

    def _fresh(self) -> _Rollout:
        runner = None if self.spec.per_env_step else \
            ChunkRunner(self.agent, self.ddim_steps, policy=self._policy)
        return _Rollout(runner)

    def _chunk_actions(self, ctx, obs: list, deterministic: bool) -> np.ndarray:
        envs = ctx["envs"]
        for rollout, o in zip(envs, obs):
            (rollout.runner.push if rollout.started else rollout.runner.start)(o)
            rollout.started = True
        actions = next_actions([r.queue for r in envs],
                               lambda need: self.spec.plan(self, envs, need, deterministic))
        return actions.astype(self.action_space.dtype)

    # -- checkpoints -------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """One zip: the base agent's checkpoint, the SB3 model, and how they combine."""
        path = Path(path)
        if path.suffix != ".zip":
            path = path.with_name(path.name + ".zip")
        path.parent.mkdir(parents=True, exist_ok=True)
        algorithms = sb3_algorithms().items()  # the exact class first (sac-na is a SAC)
        algo = next((k for k, v in algorithms if type(self.model) is v), None) or \
            next(k for k, v in algorithms if isinstance(self.model, v))
        meta = {"agent_class": type(self).__name__, "agent_module": type(self).__module__,
                "format_version": 1, "base_agent_module": type(self.agent).__module__,
                "method": self.method, "algo": algo, "latent_bound": self.latent_bound,
                "scale": self.scale, "ddim_steps": self.ddim_steps,
                "base_agent_class": type(self.agent).__name__,
                "env_id": self.env_id, "env_kwargs": self.env_kwargs}
        with tempfile.TemporaryDirectory() as tmp:
            base = self.agent.save(Path(tmp) / "base.zip", include_optimizer=False)
            rl = io.BytesIO()
            self.model.save(rl)
            # base.zip and SB3's rl.zip are stored as they are (checkpoint.py: floats do
            # not deflate); the JSON is deflated.
            with written_atomically(path) as partial, \
                    zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_STORED) as zf:
                zf.writestr("meta.json", json.dumps(meta, indent=2),
                            compress_type=zipfile.ZIP_DEFLATED)
                zf.write(base, "base.zip")
                zf.writestr("rl.zip", rl.getvalue())
                if self.codebook is not None:
                    zf.writestr("codebook.npy", _npy(self.codebook))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, env=None, device: str = "cpu", **_overrides):
        from imle_agents.common.registry import checkpoint_agent_class

        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if not {"meta.json", "base.zip", "rl.zip"} <= names:
                raise InvalidInput(f"{path} is not a SteeredAgent checkpoint (it holds "
                                   f"{sorted(names)[:5]})")
            meta = json.loads(zf.read("meta.json"))
            with tempfile.TemporaryDirectory() as tmp:
                base_path = Path(tmp) / "base.zip"
                base_path.write_bytes(zf.read("base.zip"))
                agent = checkpoint_agent_class(meta, "base_").load(base_path, env=env,
                                                                   device=device)
            model = sb3_algorithms()[meta["algo"]].load(io.BytesIO(zf.read("rl.zip")),
                                                        device=device)
            codebook = (np.load(io.BytesIO(zf.read("codebook.npy")))
                        if "codebook.npy" in names else None)
        return cls(agent, model, meta["method"], meta["latent_bound"], meta["scale"],
                   meta["ddim_steps"], codebook)


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()
