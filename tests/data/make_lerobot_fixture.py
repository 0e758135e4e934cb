"""Write tests/data/lerobot_v30_written_by_lerobot/ with LeRobot's own writer, and read an
export of ours back with LeRobot's own reader. Not part of the suite: lerobot does not
install beside torch 2.13 (it pins torch<2.11 and torchvision), so it was run by hand:

    pip install --target /tmp/lr --no-deps lerobot==0.4.4 "accelerate>=1.10,<2"
    pip install --target /tmp/lr "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" \
        "av>=15,<16" draccus==0.10.0 "deepdiff<9" pandas jsonlines einops termcolor \
        -c constraints.txt
    PYTHONPATH=/tmp/lr python tests/data/make_lerobot_fixture.py write OUT_DIR
    PYTHONPATH=/tmp/lr python tests/data/make_lerobot_fixture.py read EXPORTED_DIR

torchvision is replaced by a stand-in module: LeRobot imports it at module level for
image transforms and torchvision video decoding, neither of which this uses (so ``read``
checks the non-video features; our mp4s are checked by PyAV's decoder there instead).
"""

import importlib.machinery
import sys
import types

import numpy as np


def stand_in_torchvision() -> None:
    names = ["torchvision", "torchvision.transforms", "torchvision.transforms.v2",
             "torchvision.transforms.v2.functional", "torchvision.io"]
    modules = {n: types.ModuleType(n) for n in names}
    for name, module in modules.items():
        module.__spec__ = importlib.machinery.ModuleSpec(name, None)
        parent, _, child = name.rpartition(".")
        if parent:
            setattr(modules[parent], child, module)
    for module in (modules["torchvision.transforms"], modules["torchvision.transforms.v2"]):
        for cls in ("Compose", "Lambda", "Transform", "ToTensor", "Resize", "ColorJitter",
                    "RandomResizedCrop", "RandomAffine", "RandomErasing", "Normalize",
                    "RandomHorizontalFlip", "ToDtype", "RandomSharpness"):
            setattr(module, cls, type(cls, (), {"__init__": lambda self, *a, **k: None}))
    sys.modules.update(modules)


def write(root: str) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
                "observation.images.top": {"dtype": "video", "shape": (32, 32, 3),
                                           "names": ["height", "width", "channels"]},
                "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = LeRobotDataset.create("local/written", fps=10, features=features, root=root,
                               use_videos=True)
    rng = np.random.default_rng(0)
    for n in (5, 7, 9):
        frames = np.zeros((n, 32, 32, 3), np.uint8)
        frames[..., 0] = np.linspace(0, 200, 32)[None, None, :]
        for t in range(n):
            frames[t, 8:16, (2 * t) % 24:(2 * t) % 24 + 8] = (250, 250, 40)
        state = rng.normal(size=(n, 2)).astype(np.float32)
        action = rng.normal(size=(n, 2)).astype(np.float32)
        for t in range(n):
            ds.add_frame({"observation.state": state[t], "observation.images.top": frames[t],
                          "action": action[t], "task": "push"})
        ds.save_episode()
    ds.finalize()


def read(root: str) -> None:
    import av
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/exported", root=root)
    print(f"LeRobotDataset: {ds.num_episodes} episodes, {ds.num_frames} frames, {ds.fps} fps")
    last = ds.hf_dataset[len(ds.hf_dataset) - 1]
    print("last frame:", {k: v.tolist() for k, v in last.items() if hasattr(v, "tolist")})
    for key in ds.meta.video_keys:
        path = ds.root / ds.meta.get_video_file_path(0, key)
        with av.open(str(path)) as container:
            frames = sum(1 for _ in container.decode(video=0))
        print(f"{key}: {frames} frames decoded by PyAV ({ds.num_frames} in the data)")


if __name__ == "__main__":
    stand_in_torchvision()
    {"write": write, "read": read}[sys.argv[1]](sys.argv[2])
