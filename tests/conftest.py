import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")

import warnings  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(2)
warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
warnings.filterwarnings("ignore", message=".*render_mode.*human.*")

from pathlib import Path  # noqa: E402

SHIPPED_PUSHT = Path(__file__).resolve().parent.parent / "datasets/pusht/pusht_expert_200.hdf5"


@pytest.fixture(scope="session")
def pusht_demos():
    from imle_gym import demos

    return demos.load(SHIPPED_PUSHT)
