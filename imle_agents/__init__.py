"""imle_agents: IMLE Policy and its baselines behind a Stable-Baselines3-style API.

>>> from imle_agents import IMLEAgent
>>> agent = IMLEAgent("MlpPolicy", env, seed=0).learn("demos.hdf5", n_steps=20_000)
>>> action, state = agent.predict(obs)
"""

__version__ = "0.1.0"

from imle_agents.diffusion import DiffusionAgent, DiffusionConfig  # noqa: E402
from imle_agents.flow_matching import FlowMatchingAgent, FlowMatchingConfig  # noqa: E402
from imle_agents.imle import IMLEAgent, IMLEConfig, rs_imle_loss  # noqa: E402

#: The agents behind ``imle train --agent NAME``.
AGENTS = {"imle": IMLEAgent, "diffusion": DiffusionAgent, "flow": FlowMatchingAgent}

__all__ = ["AGENTS", "DiffusionAgent", "DiffusionConfig", "FlowMatchingAgent",
           "FlowMatchingConfig", "IMLEAgent", "IMLEConfig", "rs_imle_loss"]
