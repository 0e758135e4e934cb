"""``imle bench kitchen-pace``: an episode's task steps and action peaks are read as the
env reports them, and the summary counts what the docs say it counts."""

from pathlib import Path

import numpy as np
import pytest

import imle_gym
from imle_agents.bench.kitchen_pace import (
    ENV_ID,
    AgentActor,
    ExpertActor,
    episode_pace,
    phase_table,
    summarize,
)
from imle_gym.errors import InvalidInput

PUSHT_CKPT = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"


class HoldsStill:
    name = "holds still"

    def start(self, env, seed):
        pass

    def act(self, obs):
        return np.zeros(9, np.float32)


def test_the_expert_does_four_tasks_in_order_and_an_idle_arm_none():
    env = imle_gym.make(ENV_ID)
    expert = episode_pace(ExpertActor(), env, 100001)
    marks = sorted(expert["done_at"].values())
    assert expert["finished"] and len(marks) == 4 and marks[-1] == expert["length"] < 280
    assert 0 < expert["peaks"].max() <= 1.0 and len(expert["peaks"]) == expert["length"]
    assert len(expert["phases"]) == expert["length"]
    assert {"kettle", "joint-space move"} <= set(expert["phases"])
    phases = phase_table([expert])
    assert sum(v["steps_per_episode"] for v in phases.values()) == expert["length"]
    idle = episode_pace(HoldsStill(), env, 100001)
    assert (idle["length"], idle["finished"], idle["done_at"]) == (280, False, {})
    assert idle["peaks"].max() == 0.0
    summary = summarize([expert, idle])
    assert summary["p"] == [0.5, 0.5, 0.5, 0.5]
    assert summary["median_length_finished"] == expert["length"]
    assert summary["median_first_task"] == marks[0]
    assert summary["median_between_tasks"] == np.median(np.diff(marks))
    # The idle episode's longest stretch is all of it; the expert's its longest gap.
    longest = max(np.diff([0, *marks]).max(), expert["length"] - marks[-1])
    assert summary["median_longest_stretch"] == np.median([longest, 280])
    assert summary["at_bound"] == pytest.approx(np.mean(expert["peaks"] > 0.99) *
                                                expert["length"] / (expert["length"] + 280))


def test_the_summary_of_a_hand_made_episode():
    episode = {"length": 280, "finished": False, "peaks": np.array([1.0, 0.5, 0.2, 1.0]),
               "done_at": {"kettle": 60, "microwave": 100, "light switch": 250}}
    summary = summarize([episode])
    assert summary["p"] == [1.0, 1.0, 1.0, 0.0]
    assert summary["median_length_finished"] is None
    assert (summary["median_first_task"], summary["median_between_tasks"],
            summary["median_longest_stretch"]) == (60, 95, 150)
    assert summary["at_bound"] == 0.5 and summary["mean_peak"] == pytest.approx(0.675)


def test_an_agent_of_another_env_is_refused():
    with pytest.raises(InvalidInput, match="Kitchen state agents"):
        AgentActor(str(PUSHT_CKPT))
