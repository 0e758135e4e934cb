"""Where the demo files shipped with the source tree are (``datasets/``), in one place.

They are not part of an installed wheel; :func:`shipped_demos` says so and how to make
the same file with the scripted expert.
"""

from __future__ import annotations

from pathlib import Path

#: The checkout's datasets folder (absent in a wheel install).
DATASETS = Path(__file__).resolve().parents[2] / "datasets"
SHIPPED = {
    "pusht": ("pusht/pusht_expert_200.hdf5", "imle/PushT-v0", 200),
    "ur3": ("ur3_block_push/ur3_expert_200.hdf5", "imle/UR3BlockPush-v0", 200),
    "ur3_dart": ("ur3_block_push/ur3_dart_200.hdf5", "imle/UR3BlockPush-v0", 200),
    "kitchen": ("kitchen/kitchen_expert_200.hdf5", "imle/Kitchen-v0", 200),
    "kitchen_dart": ("kitchen/kitchen_dart_200.hdf5", "imle/Kitchen-v0", 200),
    "lift": ("robomimic/lift_expert_200.hdf5", "imle/Lift-v0", 200),
    "can": ("robomimic/can_expert_200.hdf5", "imle/Can-v0", 200),
    "square": ("robomimic/square_expert_100.hdf5", "imle/Square-v0", 100),
    "toolhang": ("robomimic/toolhang_expert_100.hdf5", "imle/ToolHang-v0", 100),
    "transport": ("robomimic/transport_expert_70.hdf5", "imle/Transport-v0", 70),
}
#: What else ``imle collect`` was given for a file.
COLLECT_FLAGS = {"ur3_dart": " --action-noise 0.01", "kitchen_dart": " --action-noise 0.1"}
#: Tasks registered as envs with no scripted expert yet, so no shipped demos: a user
#: brings a file (robomimic's own downloads load unchanged). Every task of the paper
#: has its demos now; a new env without an expert goes here.
NOT_SHIPPED: dict[str, str] = {}


def shipped_demos(name: str = "pusht", must_exist: bool = True) -> Path:
    """The path of a shipped demo file (a name of :data:`SHIPPED`: ``"pusht"``, ``"ur3"``,
    ``"ur3_dart"`` (UR3 recorded with action noise), ``"kitchen"``, ``"kitchen_dart"``,
    ``"lift"``, ``"can"``,
    ``"square"``, ``"toolhang"``, ``"transport"``)."""
    from imle_gym.errors import MissingKey

    if name in NOT_SHIPPED:
        raise MissingKey(
            f"no demos of {NOT_SHIPPED[name]} ship here (it has no scripted expert yet): "
            f"use a file of your own, for example robomimic's {name} dataset, which loads "
            "unchanged")
    if name not in SHIPPED:
        raise MissingKey(f"no shipped demos named {name!r}; choose one of {sorted(SHIPPED)}")
    relative, env_id, n = SHIPPED[name]
    path = DATASETS / relative
    if must_exist and not path.exists():
        raise FileNotFoundError(
            f"{path} is not here: the shipped demos come with the source tree, not with an "
            f"installed wheel; make the same file with `imle collect --env {env_id} -n {n} "
            f"-o {Path(relative).name} --seed 0{COLLECT_FLAGS.get(name, '')}`, or clone the "
            "repository")
    return path
