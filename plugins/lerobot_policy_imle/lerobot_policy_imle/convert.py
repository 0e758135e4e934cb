"""One trained policy, two homes: a LeRobot checkpoint of the ``imle`` policy and an
``IMLEAgent`` checkpoint (``.zip``) hold the same network, so each converts to the other.

    imle-lerobot-convert outputs/train/x/checkpoints/last/pretrained_model -o agent.zip \\
        --env imle/PushT-v0            # then: imle eval agent.zip, imle finetune ...
    imle-lerobot-convert runs/pusht/agent.zip -o pretrained_model   # then LeRobot's API

The weights and normaliser buffers are copied unchanged (the plugin builds its network
with imle_agents' ``ChunkPolicy`` under the agent's observation keys), so both sides give
the same chunk for the same observation window and latent (``tests/test_plugin.py``).
An agent's EMA weights are what it acts with; those are the ones exported.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from gymnasium import spaces
from lerobot.configs.types import FeatureType, PolicyFeature

from imle_agents import IMLEAgent
from imle_agents.common.observations import default_policy
from imle_agents.common.policy import BOX_KEY, is_image
from imle_gym.demos.lerobot_format import lerobot_feature
from imle_gym.errors import InvalidInput, refuse_to_overwrite
from lerobot_policy_imle.configuration_imle import IMLEConfig
from lerobot_policy_imle.modeling_imle import (
    IMLEPolicy,
    demo_keys,
    observation_keys,
    observation_spaces,
)
from lerobot_policy_imle.processor_imle import make_imle_pre_post_processors


def _feature_type(name: str) -> FeatureType:
    if name.startswith("observation.image"):
        return FeatureType.VISUAL
    return FeatureType.ENV if name == "observation.environment_state" else FeatureType.STATE


def agent_to_lerobot(agent_zip: str | Path, out: str | Path, overwrite: bool = False) -> Path:
    """Write an ``IMLEAgent`` checkpoint as a LeRobot ``pretrained_model`` folder."""
    out = Path(out)
    refuse_to_overwrite(out, overwrite)
    agent = IMLEAgent.load(agent_zip, device="cpu")
    names = [agent.demo_keys.get(k, k) for k in agent.obs_spaces]
    features, keys = {}, {}
    for key, space in agent.obs_spaces.items():
        name = lerobot_feature(agent.demo_keys.get(key, key), is_image(space), names)
        shape = (space.shape[2], *space.shape[:2]) if is_image(space) else space.shape
        features[name] = PolicyFeature(type=_feature_type(name), shape=tuple(shape))
        keys[name] = key
    c = agent.config
    config = IMLEConfig(
        n_obs_steps=c.obs_horizon, horizon=c.pred_horizon, n_action_steps=c.action_horizon,
        backbone=c.backbone, down_dims=c.down_dims, kernel_size=c.kernel_size,
        n_groups=c.n_groups, mlp_hidden=c.mlp_hidden, crop_fraction=c.crop_fraction,
        image_width=c.image_width, n_samples=c.n_samples, epsilon=c.epsilon,
        optimizer_lr=c.learning_rate, optimizer_weight_decay=c.weight_decay,
        optimizer_grad_clip_norm=c.grad_clip, scheduler_warmup_steps=c.warmup_steps,
        obs_keys=keys, device="cpu", input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION,
                                                 shape=tuple(agent.action_space.shape))})
    policy = IMLEPolicy(config)
    policy.model.load_state_dict(agent.ema.averaged.state_dict())
    partial = out.with_name(out.name + ".partial")
    policy.save_pretrained(partial)
    for processor in make_imle_pre_post_processors(config):  # as lerobot-train writes them
        processor.save_pretrained(partial)
    (partial / "imle_agent.json").write_text(json.dumps(
        {"env_id": agent.env_id, "env_kwargs": agent.env_kwargs, "source": str(agent_zip)}))
    if out.exists():
        import shutil

        shutil.rmtree(out)
    partial.rename(out)
    return out


def lerobot_to_agent(pretrained: str | Path, out: str | Path, env_id: str | None = None,
                     env_kwargs: dict | None = None, overwrite: bool = False) -> Path:
    """Write a LeRobot ``imle`` checkpoint folder as an ``IMLEAgent`` ``.zip``. With an
    env, the agent takes its spaces (checked against the checkpoint's features) and is
    evaluated there by ``imle eval``; without, observations are unbounded and actions
    are clipped to the range seen in training."""
    pretrained, out = Path(pretrained), Path(out)
    refuse_to_overwrite(out, overwrite)
    if not (pretrained / "config.json").exists():
        raise InvalidInput(f"{pretrained} is not a LeRobot checkpoint folder (no config.json); "
                           "pass .../checkpoints/<step>/pretrained_model")
    policy = IMLEPolicy.from_pretrained(pretrained)
    config = policy.config
    keys, ours = observation_keys(config), demo_keys(config)
    obs_spaces = observation_spaces(config)
    norm = policy.model.action_normalizer
    action_space = spaces.Box(norm.low.numpy(), norm.high.numpy(), dtype=np.float32)
    saved = pretrained / "imle_agent.json"
    if env_id is None and saved.exists():
        meta = json.loads(saved.read_text())
        env_id, env_kwargs = meta.get("env_id"), env_kwargs or meta.get("env_kwargs")
    env = None
    if env_id:
        import imle_gym

        env = imle_gym.make(env_id, **(env_kwargs or {}))
        obs_space, action_space = env.observation_space, env.action_space
        theirs = (dict(obs_space.spaces) if isinstance(obs_space, spaces.Dict)
                  else {BOX_KEY: obs_space})
        if {k: s.shape for k, s in theirs.items()} != {k: s.shape for k, s in obs_spaces.items()}:
            raise InvalidInput(f"{env_id} observes {theirs}, the checkpoint {obs_spaces}; "
                               "pass the env and --env-kwarg obs_type=... it was trained for")
        obs_spaces = theirs
    observation_space = (obs_spaces[BOX_KEY] if list(obs_spaces) == [BOX_KEY]
                         else spaces.Dict(obs_spaces))
    agent = IMLEAgent(default_policy(observation_space), observation_space=observation_space,
                      action_space=action_space, device="cpu",
                      **config.agent_config().to_dict())
    state = policy.model.state_dict()
    agent.policy.load_state_dict(state)
    agent.ema.averaged.load_state_dict(state)
    agent.demo_keys = {keys[name]: ours[name] for name in keys}
    if env is not None:
        spec = env.spec
        agent.env_id, agent.env_kwargs = spec.id, dict(spec.kwargs or {})
        env.close()
    return agent.save(out, include_optimizer=False)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="imle-lerobot-convert",
        description="Convert an IMLE policy between LeRobot's checkpoint folder "
                    "(pretrained_model) and IMLEAgent's .zip; the direction follows SRC.")
    parser.add_argument("src", help="a pretrained_model folder, or an agent .zip")
    parser.add_argument("-o", "--out", required=True)
    parser.add_argument("--env", help="(to .zip) the env the agent acts in, e.g. imle/PushT-v0")
    parser.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    kwargs = {}
    for item in args.env_kwarg:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--env-kwarg {item!r}: write KEY=VALUE")
        kwargs[key] = value
    try:
        if Path(args.src).is_dir():
            out = lerobot_to_agent(args.src, args.out, args.env, kwargs, args.overwrite)
        elif Path(args.src).is_file():
            out = agent_to_lerobot(args.src, args.out, args.overwrite)
        else:
            raise InvalidInput(f"{args.src} does not exist")
    except (InvalidInput, FileExistsError, ValueError) as err:
        sys.exit(f"error: {err}")
    print(f"{args.src} -> {out}")


if __name__ == "__main__":
    main()
