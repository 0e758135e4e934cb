"""The CPU preset turns bfloat16 on only where the CPU computes it natively."""

import warnings

import gymnasium as gym
import pytest
import torch

import imle_gym  # noqa: F401
from imle_agents import DiffusionAgent, IMLEAgent
from imle_agents.common import presets
from imle_agents.common.presets import cpu_preset, warn_if_emulated_bf16


def test_the_preset_keeps_bf16_only_on_a_cpu_with_native_bf16():
    native = cpu_preset(IMLEAgent, native_bf16=True)
    emulated = cpu_preset(IMLEAgent, native_bf16=False)
    assert native["candidate_autocast"] and native["image_bf16"]
    assert "n_samples" not in native  # the agent's default m (20)
    assert not emulated["candidate_autocast"] and not emulated["image_bf16"]
    assert emulated["n_samples"] == 10  # float32 candidates cost twice: half as many
    changed = set(presets.FLOAT32_CPU)
    assert {k: v for k, v in native.items() if k not in changed} == \
        {k: v for k, v in emulated.items() if k not in changed}
    assert cpu_preset(IMLEAgent, reuse_latents=False, native_bf16=True)["candidate_reuse"] == 1
    for native_bf16 in (True, False):  # the baselines have no candidates
        preset = cpu_preset(DiffusionAgent, native_bf16=native_bf16)
        assert "candidate_autocast" not in preset and "n_samples" not in preset


def test_the_default_follows_this_cpus_capability(monkeypatch):
    monkeypatch.setattr(presets, "cpu_has_native_bf16", lambda: False)
    assert not cpu_preset(IMLEAgent)["candidate_autocast"]
    monkeypatch.setattr(presets, "cpu_has_native_bf16", lambda: True)
    assert cpu_preset(IMLEAgent)["candidate_autocast"]


def test_training_in_emulated_bf16_warns_and_names_the_key_to_turn_off(monkeypatch):
    monkeypatch.setattr(presets, "cpu_has_native_bf16", lambda: False)
    agent = IMLEAgent("MlpPolicy", gym.make("imle/PushT-v0"), candidate_autocast=True,
                      image_bf16=True)
    with pytest.warns(UserWarning, match=r"candidate_autocast=False") as caught:
        warn_if_emulated_bf16(agent.config, torch.device("cpu"), has_images=False)
    assert "image_bf16" not in str(caught[0].message)  # no images: that key does nothing
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_if_emulated_bf16(agent.config, torch.device("cuda"), has_images=False)
        monkeypatch.setattr(presets, "cpu_has_native_bf16", lambda: True)
        warn_if_emulated_bf16(agent.config, torch.device("cpu"), has_images=True)

