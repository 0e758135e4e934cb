"""Networks shared by every agent: generator backbones and the observation encoder."""

from imle_agents.nets.obs_encoder import ObsEncoder
from imle_agents.nets.resnet import ResNet18GN
from imle_agents.nets.unet1d import ConditionalUnet1D, MlpGenerator

__all__ = ["ConditionalUnet1D", "MlpGenerator", "ObsEncoder", "ResNet18GN"]
