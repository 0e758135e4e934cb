"""Write tests/data/minari_kitchen_written_by_minari/ with Minari's own DataCollector.

Not part of the suite: Minari's writer needs jax (``minari[create]``), which the tests do
not install. Run by hand with minari 0.5.4 and gymnasium-robotics 1.4.2:

    pip install --target /tmp/jax "jax[cpu]"     # then remove numpy from /tmp/jax
    PYTHONPATH=/tmp/jax python tests/data/make_minari_fixture.py tests/data

Three random-action episodes of FrankaKitchen-v1 (microwave and kettle, 6 steps each).
"""

import shutil
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import gymnasium_robotics
import minari


def main(out: str) -> None:
    gym.register_envs(gymnasium_robotics)
    with tempfile.TemporaryDirectory() as tmp:
        import os

        os.environ["MINARI_DATASETS_PATH"] = tmp
        env = minari.DataCollector(gym.make("FrankaKitchen-v1", max_episode_steps=6,
                                            tasks_to_complete=["microwave", "kettle"]))
        env.action_space.seed(0)
        for seed in range(3):
            env.reset(seed=seed)
            done = False
            while not done:
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                done = terminated or truncated
        env.create_dataset(dataset_id="test/kitchen-v0", algorithm_name="random actions",
                           author="imle-policy tests", author_email="tests@example.com",
                           code_permalink="tests/data/make_minari_fixture.py",
                           description="A 3-episode fixture for the Minari importer.")
        target = Path(out) / "minari_kitchen_written_by_minari"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(Path(tmp) / "test" / "kitchen-v0", target)
    print(f"wrote {target}")


if __name__ == "__main__":
    main(sys.argv[1])
