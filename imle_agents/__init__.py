"""imle_agents: IMLE Policy and its baselines behind a Stable-Baselines3-style API.

>>> from imle_agents import IMLEAgent
>>> agent = IMLEAgent("MlpPolicy", env, seed=0).learn("demos.hdf5", n_steps=20_000)
>>> action, state = agent.predict(obs)
"""

from imle_agents.common.registry import AGENT_CLASSES
from imle_agents.diffusion import DiffusionAgent, DiffusionConfig
from imle_agents.flow_matching import FlowMatchingAgent, FlowMatchingConfig
from imle_agents.imle import IMLEAgent, IMLEConfig, rs_imle_loss
from imle_agents.version import __version__

#: The agents behind ``imle train --agent NAME`` (each module registers its own).
AGENTS = AGENT_CLASSES

__all__ = ["AGENTS", "__version__", "DiffusionAgent", "DiffusionConfig", "FlowMatchingAgent",
           "FlowMatchingConfig", "IMLEAgent", "IMLEConfig", "rs_imle_loss"]
