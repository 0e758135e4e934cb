"""The ``imle`` policy's LeRobot processors: batching and device placement only (the
policy normalises with its own buffers, see ``configuration_imle``)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_pre_post_processors,
)

from lerobot_policy_imle.configuration_imle import IMLEConfig


def make_imle_pre_post_processors(
    config: IMLEConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats,
                                            normalizer_device=config.device)
