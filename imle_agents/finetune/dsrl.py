"""DSRL's pieces for latent steering (Wagenmaker et al., 2025, "Steering Your Diffusion
Policy with Latent Space Reinforcement Learning"): wide MLPs with LayerNorm, and
DSRL-NA, SAC whose latent critic is distilled from a critic on the executed chunks.

DSRL-NA ("noise aliasing"): many latents give the same chunk, so a critic on the latent
alone learns each chunk's value once per latent that made it. ``NoiseAliasedSAC`` keeps
a second pair of critics ``Q_A(s, chunk)`` on what was executed, trained by TD on the
replay buffer with the next chunk decoded from the actor's next latent; the latent
critic ``Q_W(s, w)`` (SB3's own) is regressed onto ``Q_A(s, decode(s, w))`` for latents
drawn from the prior and from the actor, which needs no env step; the actor climbs
``Q_W`` with SAC's entropy term, as in plain SAC. Written on SB3's SAC: its actor,
entropy tuning, replay buffer, saving and loading stay SB3's.

The frozen policy (``ChunkDecoder``) is attached after the model is made or loaded
(``attach``) and never saved with it: a saved model acts as any SAC does.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.utils import polyak_update
from torch import nn

from imle_agents.common.context import executed_part
from imle_agents.finetune.latent import ChunkRunner
from imle_gym.errors import InvalidInput


class LayerNormReLU(nn.Module):
    """LayerNorm over the features, then ReLU: DSRL's hidden layers as SB3 builds them
    (``activation_fn``, made without the width, so the norm has no learned scale or
    shift)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(F.layer_norm(x, x.shape[-1:]))


def network_options(net_arch, layer_norm: bool) -> dict:
    """SB3 ``policy_kwargs`` for actor and critics of ``net_arch`` (None: SB3's)."""
    options = {}
    if net_arch is not None:
        options["net_arch"] = list(net_arch)
    if layer_norm:
        options["activation_fn"] = LayerNormReLU
    return options


class ChunkDecoder:
    """The frozen policy as ``Q_A``'s input: RL observations (B, D) and SB3-scaled
    latents (B, T_p * A) in [-1, 1] -> the executed part of their chunks, normalised and
    flat (B, T_a * A), as :meth:`ChunkRunner.chunk_feature` records them in the env."""

    def __init__(self, agent, latent_bound: float, ddim_steps: int = 10) -> None:
        self.runner = ChunkRunner(agent, ddim_steps)
        policy = self.runner.policy
        if policy.image_keys:
            raise InvalidInput("--algo sac-na decodes chunks from the RL observation, which "
                               "holds the window of state vectors only: for a policy on "
                               f"images ({', '.join(policy.image_keys)}) use --algo sac")
        self.policy, self.latent_bound = policy, latent_bound
        self.sizes = [(k, policy.obs_normalizers[k].low.numel()) for k in policy.vector_keys]
        self.dim = self.runner.t_a * int(np.prod(agent.action_space.shape))

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor, scaled_latent: torch.Tensor) -> torch.Tensor:
        t_o, batch = self.runner.t_o, obs.shape[0]
        window, start = {}, 0
        for key, size in self.sizes:  # ChunkRunner.observation: key after key, flattened
            window[key] = obs[:, start:start + t_o * size].reshape(batch, t_o, size)
            start += t_o * size
        z = (scaled_latent * self.latent_bound).reshape(batch, *self.runner.chunk_shape)
        chunks = self.policy.action_normalizer.unnormalize(
            self.policy.decode(self.policy.encoder(window), z))
        executed = executed_part(chunks.numpy(), t_o, self.runner.t_a, self.runner.low,
                                 self.runner.high)
        normalised = self.policy.action_normalizer.normalize(torch.as_tensor(executed))
        return normalised.reshape(batch, -1).float()


class ChunkReplayBuffer(ReplayBuffer):
    """SB3's replay buffer with each transition's executed chunk (``info["chunk"]``, from
    :class:`~imle_agents.finetune.latent.LatentSteeringEnv`) kept beside its latent: the
    stored action row is ``[latent, chunk]``."""

    def __init__(self, buffer_size, observation_space, action_space, *args,
                 chunk_dim: int, **kwargs) -> None:
        self.latent_dim = int(np.prod(action_space.shape))
        wide = spaces.Box(-np.inf, np.inf, (self.latent_dim + chunk_dim,), np.float32)
        super().__init__(buffer_size, observation_space, wide, *args, **kwargs)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        if any("chunk" not in info for info in infos):
            raise InvalidInput("sac-na needs each step's executed chunk in info['chunk']: "
                               "train it on LatentSteeringEnv (imle finetune --method latent)")
        chunks = np.stack([np.asarray(info["chunk"], np.float32) for info in infos])
        action = np.asarray(action, np.float32).reshape(len(infos), -1)
        super().add(obs, next_obs, np.concatenate([action, chunks], axis=1), reward, done,
                    infos)


class NoiseAliasedSAC(SAC):
    """SAC over the latent with DSRL-NA's critic on executed chunks (module docstring).

    :param chunk_dim: size of a flat executed chunk, ``T_a * action_dim``.
    Call :meth:`attach` with a :class:`ChunkDecoder` before ``learn``.
    """

    def __init__(self, policy, env, chunk_dim: int = 0, **kwargs) -> None:
        self.chunk_dim, self.decoder = chunk_dim, None
        kwargs["replay_buffer_class"] = ChunkReplayBuffer
        kwargs["replay_buffer_kwargs"] = {**(kwargs.get("replay_buffer_kwargs") or {}),
                                          "chunk_dim": chunk_dim}
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        box = spaces.Box(-1, 1, (self.chunk_dim,), np.float32)

        def critic() -> ContinuousCritic:
            kwargs = self.policy._update_features_extractor(self.policy.critic_kwargs, None)
            return ContinuousCritic(**{**kwargs, "action_space": box}).to(self.device)

        self.chunk_critic, self.chunk_critic_target = critic(), critic()
        self.chunk_critic_target.load_state_dict(self.chunk_critic.state_dict())
        self.chunk_critic_target.set_training_mode(False)
        self.chunk_critic.optimizer = self.policy.optimizer_class(
            self.chunk_critic.parameters(), lr=self.lr_schedule(1),
            **self.policy.optimizer_kwargs)

    def attach(self, decoder: ChunkDecoder) -> NoiseAliasedSAC:
        if decoder.dim != self.chunk_dim:
            raise InvalidInput(f"the decoder makes chunks of {decoder.dim} values; this model "
                               f"was made for {self.chunk_dim}")
        self.decoder = decoder
        return self

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "chunk_critic", "chunk_critic_target",
                "decoder"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "chunk_critic", "chunk_critic_target",
                "chunk_critic.optimizer"], variables

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.decoder is None:
            raise InvalidInput("NoiseAliasedSAC.learn needs the frozen policy: call "
                               "model.attach(ChunkDecoder(agent, latent_bound)) first")
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer, self.chunk_critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        width = self.replay_buffer.latent_dim
        losses = {"actor": [], "chunk_critic": [], "latent_critic": [], "ent_coef": []}
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            obs, chunk = data.observations, data.actions[:, width:]
            discounts = data.discounts if data.discounts is not None else self.gamma
            latent_pi, log_prob = self.actor.action_log_prob(obs)
            log_prob = log_prob.reshape(-1, 1)
            if self.ent_coef_optimizer is not None:
                ent_coef = torch.exp(self.log_ent_coef.detach())
                ent_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                self.ent_coef_optimizer.zero_grad()
                ent_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            losses["ent_coef"].append(ent_coef.item())

            # Q_A: TD on the executed chunks, the next chunk from the actor's next latent.
            with torch.no_grad():
                next_latent, _ = self.actor.action_log_prob(data.next_observations)
                next_chunk = self.decoder(data.next_observations, next_latent)
                next_q = torch.cat(self.chunk_critic_target(data.next_observations,
                                                            next_chunk), dim=1)
                target = data.rewards + (1 - data.dones) * discounts * next_q.min(1, True)[0]
            chunk_loss = 0.5 * sum(F.mse_loss(q, target)
                                   for q in self.chunk_critic(obs, chunk))
            self.chunk_critic.optimizer.zero_grad()
            chunk_loss.backward()
            self.chunk_critic.optimizer.step()
            losses["chunk_critic"].append(chunk_loss.item())

            # Q_W: distilled from Q_A on latents of the prior N(0, I) (clipped to the
            # bound) and of the actor, no env step needed.
            with torch.no_grad():
                half = max(1, len(obs) // 2)
                prior = torch.randn_like(latent_pi[:half]) / self.decoder.latent_bound
                latents = torch.cat([prior.clamp(-1, 1), latent_pi[half:].detach()])
                q_a = torch.cat(self.chunk_critic(obs, self.decoder(obs, latents)), dim=1)
                distilled = q_a.min(1, True)[0]
            latent_loss = 0.5 * sum(F.mse_loss(q, distilled)
                                    for q in self.critic(obs, latents))
            self.critic.optimizer.zero_grad()
            latent_loss.backward()
            self.critic.optimizer.step()
            losses["latent_critic"].append(latent_loss.item())

            q_pi = torch.cat(self.critic(obs, latent_pi), dim=1).min(1, True)[0]
            actor_loss = (ent_coef * log_prob - q_pi).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            losses["actor"].append(actor_loss.item())
            polyak_update(self.chunk_critic.parameters(), self.chunk_critic_target.parameters(),
                          self.tau)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in losses.items():
            self.logger.record(f"train/{name}" + ("" if name == "ent_coef" else "_loss"),
                               float(np.mean(values)))
