"""IMLE Policy inside LeRobot: ``lerobot-train --policy.type=imle --dataset.root=DIR``.

Importing this package registers the ``imle`` policy type with LeRobot (LeRobot imports
it by its distribution name). The policy is imle_agents' own :class:`ChunkPolicy` with
its RS-IMLE loss and its normalisers, so a checkpoint of either side converts to the
other (``imle convert-policy``; see docs/envs/lerobot.md).
"""

from lerobot_policy_imle.configuration_imle import IMLEConfig

__all__ = ["IMLEConfig"]
