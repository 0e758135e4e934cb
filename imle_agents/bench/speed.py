"""Inference and training speed of IMLE against Diffusion and Flow Matching, one run.

    imle bench speed [--quick] [--down-dims 256,512,1024] [--threads N] [--device cpu]

Action-chunk generations per second at batch 1 (one re-plan: encode the observation
window, generate, select), for state observations and for two 96x96 camera images plus
the agent position, with the same UNet for every method; the median over re-plans after
warm-up, and the ratio to Diffusion with 100 DDPM steps measured in the same run. The
amortised control frequency is ``T_a`` (8) times the chunk rate when inference dominates.
Also the time of one training step per method (batch 64; m = 20 for IMLE), and the
batch-1 chunk rate of the bare policy module in torch beside its ONNX export in
onnxruntime (``agent.export``), for IMLE and Flow.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

from imle_agents import DiffusionAgent, FlowMatchingAgent, IMLEAgent
from imle_agents.bench.common import add_device_argument, machine, markdown_table, write_results
from imle_agents.common.export import example_inputs
from imle_agents.common.observations import default_policy

METHODS = {
    "IMLE (plain)": (IMLEAgent, {}),
    "IMLE (consistency, 32)": (IMLEAgent, {"consistency": True, "n_candidates": 32}),
    "Diffusion (DDPM 100)": (DiffusionAgent, {}),
    "Diffusion (DDIM 10)": (DiffusionAgent, {"sampler": "ddim", "n_inference_steps": 10}),
    "Flow (1 step)": (FlowMatchingAgent, {"n_inference_steps": 1}),
    "Flow (10 steps)": (FlowMatchingAgent, {"n_inference_steps": 10}),
}
ACTIONS = spaces.Box(0, 512, (2,), np.float32)
OBSERVATIONS = {
    "state": spaces.Box(0, 512, (5,), np.float32),
    "2 cameras": spaces.Dict({"cam0": spaces.Box(0, 255, (96, 96, 3), np.uint8),
                              "cam1": spaces.Box(0, 255, (96, 96, 3), np.uint8),
                              "agent_pos": spaces.Box(0, 512, (2,), np.float32)}),
}


def untrained(cls, obs_space, config, device: str = "cpu", action_space=ACTIONS):
    """An agent whose normalisers span the spaces: speed does not depend on the weights."""
    agent = cls(default_policy(obs_space), observation_space=obs_space,
                action_space=action_space, device=device, **config)
    for policy in (agent.policy, agent.ema.averaged):
        policy.fit_to_spaces(agent.obs_spaces, action_space)
    return agent


def replan_seconds(agent, obs, replans: int) -> float:
    agent.reset()
    t_a = agent.config.action_horizon
    for _ in range(2 * t_a):  # warm-up: two re-plans
        agent.predict(obs)
    times = []
    for i in range(replans * t_a):
        start = time.perf_counter()
        agent.predict(obs)
        if i % t_a == 0:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def train_step_seconds(agent, obs_space, steps: int) -> float:
    from imle_gym.demos import DemoDataset, Episode, SequenceDataset

    rng = np.random.default_rng(0)
    n = 80
    obs = {k: (rng.integers(0, 255, (n, *s.shape), dtype=np.uint8) if s.dtype == np.uint8
               else rng.uniform(0, 512, (n, *s.shape)).astype(np.float32))
           for k, s in agent.obs_spaces.items()}
    if not isinstance(obs_space, spaces.Dict):
        obs = {"state": obs["obs"]}
        agent.demo_keys = {"obs": "state"}
    else:
        agent.demo_keys = {k: k for k in obs}
    episode = Episode(rng.uniform(0, 512, (n, 2)).astype(np.float32), obs)
    windows = SequenceDataset(DemoDataset([episode]), list(obs), agent.config.obs_horizon,
                              agent.config.pred_horizon)
    batch = windows.batch(np.arange(agent.config.batch_size))
    agent.trainer.train_step(batch)  # warm-up
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        agent.trainer.train_step(batch)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def deployed_rates(agent, tmp: Path, repeats: int) -> tuple[float, float]:
    """Chunks per second at batch 1 of the bare policy module in torch and of its ONNX
    export in onnxruntime, on the same inputs (no predict() bookkeeping in either)."""
    import onnxruntime as ort

    inputs = example_inputs(agent, batch=1)
    path = agent.export(tmp / f"{type(agent).__name__}.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {k: v.numpy() for k, v in inputs.items()}
    obs = {k: v.to(agent.device) for k, v in inputs.items() if k not in ("z", "noise")}
    policy = agent.ema.averaged

    def torch_call():
        with torch.no_grad():
            policy(obs, inputs["z"].to(agent.device))

    rates = []
    for call in (torch_call, lambda: session.run(["chunk"], feed)):
        for _ in range(3):
            call()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        rates.append(1.0 / float(np.median(times)))
    return rates[0], rates[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (minutes on a CPU)")
    parser.add_argument("--down-dims", default="256,512,1024")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--no-train", action="store_true", help="skip the training-step timing")
    add_device_argument(parser)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    dims = tuple(int(d) for d in args.down_dims.split(","))
    replans = 5 if args.quick else 30
    data = {"machine": machine(), "down_dims": dims, "replans": replans, "results": {}}
    rows = []
    for obs_name, obs_space in OBSERVATIONS.items():
        rates = {}
        sample_obs = obs_space.sample()
        for name, (cls, config) in METHODS.items():
            agent = untrained(cls, obs_space, {"down_dims": dims, **config}, args.device)
            rates[name] = 1.0 / replan_seconds(agent, sample_obs, replans)
        base = rates["Diffusion (DDPM 100)"]
        for name, rate in rates.items():
            data["results"][f"{obs_name} / {name}"] = {"chunk_hz": rate, "vs_ddpm100": rate / base}
            rows.append([obs_name, name, f"{rate:,.1f}", f"{rate / base:,.1f}x",
                         f"{rate * 8:,.0f}"])
    table = markdown_table(["obs", "method", "chunks/s (batch 1)", "vs DDPM-100",
                            "control Hz (x T_a)"], rows)
    deploy_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for obs_name, obs_space in OBSERVATIONS.items():
            for name in ("IMLE (plain)", "Flow (1 step)"):
                cls, config = METHODS[name]
                agent = untrained(cls, obs_space, {"down_dims": dims, **config}, args.device)
                torch_hz, ort_hz = deployed_rates(agent, Path(tmp), 10 * replans)
                data["results"][f"deployed / {obs_name} / {name}"] = {
                    "torch_chunk_hz": torch_hz, "onnxruntime_chunk_hz": ort_hz}
                deploy_rows.append([obs_name, name, f"{torch_hz:,.1f}", f"{ort_hz:,.1f}",
                                    f"{ort_hz / torch_hz:.2f}x"])
    table += "\n\n" + markdown_table(
        ["obs", "exported policy", "torch chunks/s (batch 1)", "onnxruntime chunks/s",
         "onnxruntime / torch"], deploy_rows)
    if not args.no_train:
        train_rows = []
        steps = 2 if args.quick else 5
        for name in ("IMLE (plain)", "Diffusion (DDPM 100)", "Flow (1 step)"):
            cls, config = METHODS[name]
            agent = untrained(cls, OBSERVATIONS["state"], {"down_dims": dims, **config},
                              args.device)
            seconds = train_step_seconds(agent, OBSERVATIONS["state"], steps)
            data["results"][f"train step / {name}"] = {"seconds": seconds}
            train_rows.append([name, f"{seconds:.3f}"])
        table += "\n\n" + markdown_table(["training step (state obs, batch 64)", "seconds"],
                                         train_rows)
    table += (f"\n\nUNet {dims}, {args.threads} CPU threads, {data['machine']['cpu']}, "
              f"{data['machine']['date']}; medians over {replans} re-plans after warm-up.")
    write_results(Path(args.out), "speed", table, data)


if __name__ == "__main__":
    main()
