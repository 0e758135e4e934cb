"""The policy as one module: old checkpoints, inference-only saves, export."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from imle_agents import DiffusionAgent, FlowMatchingAgent, IMLEAgent
from imle_agents.common.policy import ChunkPolicy

DATA = Path(__file__).resolve().parent.parent / "data"
CLASSES = {"imle": IMLEAgent, "flow": FlowMatchingAgent, "diffusion": DiffusionAgent}


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_a_checkpoint_written_before_chunkpolicy_loads_and_predicts_the_same(name):
    """tests/data/*_format1.zip were written by the agents before the policy became one
    module (normalisers outside its state_dict), with the outputs they gave then."""
    reference = json.loads((DATA / "format1_reference.json").read_text())[name]
    agent = CLASSES[name].load(DATA / f"pusht_{name}_format1.zip", device="cpu")
    assert isinstance(agent.policy, ChunkPolicy) and agent.policy.fitted
    obs = np.array(reference["obs"], np.float32)
    action, _ = agent.predict(obs, deterministic=True)
    # Env units (0..512): float32 rounding of another thread count stays under 1e-3.
    np.testing.assert_allclose(action, reference["predict_deterministic"], rtol=0, atol=1e-3)
    np.testing.assert_allclose(agent.sample(obs[0], n=3, seed=0), reference["sample_seed0"],
                               rtol=0, atol=1e-3)
    assert agent.num_steps == 3 and agent.optimizer.state  # it can resume training


def test_normalisers_are_buffers_of_the_policy(pusht_demos):
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, down_dims=(8, 16),
                      n_groups=4, batch_size=8, n_samples=4)
    assert not agent.policy.fitted
    agent.learn(pusht_demos.subset(2, seed=0), n_steps=1)
    state = agent.policy.state_dict()
    assert {"action_normalizer.low", "action_normalizer.high", "obs_normalizers.obs.low"} \
        <= set(state)
    window = {"obs": torch.as_tensor(pusht_demos[0].obs["state"][:2][None])}
    z = torch.zeros(1, *agent.chunk_shape)
    chunk = agent.ema.averaged(window, z)  # env units in, env units out
    assert chunk.shape == (1, 16, 2) and float(chunk.min()) > -100


def test_an_inference_only_checkpoint_is_smaller_and_predicts_the_same(tmp_path, pusht_demos):
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, down_dims=(16, 32),
                      n_groups=4, batch_size=8, n_samples=4)
    agent.learn(pusht_demos.subset(2, seed=0), n_steps=2)
    full, slim = agent.save(tmp_path / "full.zip"), agent.save(tmp_path / "slim.zip",
                                                               include_optimizer=False)
    assert slim.stat().st_size < 0.4 * full.stat().st_size
    obs = pusht_demos[0].obs["state"][:3]
    a, b = IMLEAgent.load(full), IMLEAgent.load(slim)
    np.testing.assert_array_equal(a.predict(obs, deterministic=True)[0],
                                  b.predict(obs, deterministic=True)[0])


def _fitted(cls, obs_space, action_space, **config):
    """A small agent whose normalisers are set from the spaces (export needs no training)."""
    from gymnasium import spaces

    policy = "MultiInputPolicy" if isinstance(obs_space, spaces.Dict) else "MlpPolicy"
    agent = cls(policy, observation_space=obs_space, action_space=action_space, seed=0,
                device="cpu", down_dims=(16, 32), n_groups=4, **config)
    for p in (agent.policy, agent.ema.averaged):
        p.fit_to_spaces(agent.obs_spaces, action_space)
    return agent


def _spaces(pixels: bool):
    from gymnasium import spaces

    act = spaces.Box(0, 512, (2,), np.float32)
    if not pixels:
        return spaces.Box(0, 512, (5,), np.float32), act
    cam = spaces.Box(0, 255, (24, 24, 3), np.uint8)
    return spaces.Dict({"cam0": cam, "cam1": cam,
                        "agent_pos": spaces.Box(0, 512, (2,), np.float32)}), act


HALF_RANGE = 256.0  # actions in [0, 512]: agreement is judged in normalised units

CASES = [("imle-state", IMLEAgent, False, {}), ("imle-2cams", IMLEAgent, True, {}),
         ("flow-state", FlowMatchingAgent, False, {"timestep_embed_dim": 8,
                                                   "n_inference_steps": 3}),
         ("ddpm-state", DiffusionAgent, False, {"timestep_embed_dim": 8, "n_train_steps": 5,
                                                "n_inference_steps": 5})]


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
@pytest.mark.parametrize("name,cls,pixels,config", CASES, ids=[c[0] for c in CASES])
def test_exported_policy_agrees_with_torch(tmp_path, fmt, name, cls, pixels, config):
    from imle_agents.common.export import example_inputs

    agent = _fitted(cls, *_spaces(pixels), **config)
    path = agent.export(tmp_path / f"p.{fmt}", format=fmt)
    inputs = example_inputs(agent, batch=3)
    obs = {k: v for k, v in inputs.items() if k not in ("z", "noise")}
    with torch.no_grad():
        expected = agent.ema.averaged(obs, inputs["z"], inputs.get("noise")).numpy()
    got = _run_exported(path, fmt, inputs)
    assert got.shape == expected.shape == (3, 16, 2)
    np.testing.assert_allclose(got / HALF_RANGE, expected / HALF_RANGE, rtol=0, atol=1e-4)


def test_exported_candidate_pass_and_the_numpy_selection(tmp_path):
    from imle_agents.common.export import example_inputs

    agent = _fitted(IMLEAgent, *_spaces(False))
    path = agent.export(tmp_path / "c.onnx", candidates=True)
    inputs = example_inputs(agent, candidates=True, batch=2, k=5)
    candidates = _run_exported(path, "onnx", inputs)  # (B, k, T_p, A), env units
    with torch.no_grad():
        expected = agent.ema.averaged.candidates(
            {k: v for k, v in inputs.items() if k != "z"}, inputs["z"]).numpy()
    np.testing.assert_allclose(candidates / HALF_RANGE, expected / HALF_RANGE, rtol=0,
                               atol=1e-4)
    # The selection of docs/agents.md, in numpy, picks what the agent would pick.
    from imle_agents.imle import consistent_choice

    bounds = agent.policy.action_normalizer
    low, high = bounds.low.numpy(), bounds.high.numpy()
    previous = candidates[:, 3]  # as if the last plan had been candidate 3
    t_a, overlap = agent.config.action_horizon, agent.consistency_overlap
    gaps = np.linalg.norm(((candidates[:, :, :overlap] - previous[:, None, t_a:t_a + overlap])
                           / ((high - low) / 2)).reshape(2, 5, -1), axis=-1)
    norm = agent.policy.action_normalizer.normalize
    picks = consistent_choice(norm(torch.as_tensor(candidates)),
                              [norm(torch.as_tensor(p)) for p in previous], t_a, overlap)
    np.testing.assert_array_equal(gaps.argmin(axis=1), picks.numpy())


def _run_exported(path, fmt, inputs):
    if fmt == "torchscript":
        module = torch.jit.load(str(path))
        with torch.no_grad():
            return module(*inputs.values()).numpy()
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(["chunk"], {k: v.numpy() for k, v in inputs.items()})[0]


def test_shared_machinery_and_fine_tuning_import_no_method_module(tmp_path, pusht_demos):
    """common/ and finetune/ see agents through the registry and the policy module only:
    a checkpoint names the module of its class, and a sampler gives its deterministic
    form itself, so neither imports IMLE, Diffusion, Flow or the package face."""
    import ast

    import imle_agents
    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class

    root = Path(imle_agents.__file__).parent
    methods = {"imle_agents", "imle_agents.imle", "imle_agents.diffusion",
               "imle_agents.flow_matching"}
    for path in [*root.glob("common/*.py"), *root.glob("finetune/*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            names = ({node.module} if isinstance(node, ast.ImportFrom) else
                     {a.name for a in node.names} if isinstance(node, ast.Import) else set())
            assert not names & methods, f"{path.name} imports {names & methods}"
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, down_dims=(16, 32),
                      n_groups=4, n_samples=4).learn(pusht_demos.subset(3, seed=0), n_steps=1)
    agent.save(tmp_path / "imle.zip")
    meta = read_meta(tmp_path / "imle.zip")
    assert meta["agent_module"] == "imle_agents.imle"
    assert checkpoint_agent_class(meta) is IMLEAgent
    old = {k: v for k, v in meta.items() if k != "agent_module"}  # before modules were named
    assert checkpoint_agent_class(old) is IMLEAgent


def test_a_stochastic_sampler_gives_its_deterministic_form():
    from imle_agents import DiffusionAgent

    agent = DiffusionAgent("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, down_dims=(16, 32),
                           n_groups=4, timestep_embed_dim=8, n_train_steps=20,
                           n_inference_steps=20)
    sampler = agent.policy.sampler
    assert sampler.noise_steps == 19
    ddim = sampler.deterministic(5)
    assert ddim.noise_steps == 0 and ddim.ddim and len(ddim.timesteps) == 5
    assert ddim.deterministic(5) is ddim and sampler.timesteps[0] == 19  # its own unchanged
