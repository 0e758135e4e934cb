"""``imle bench toolhang-stages``: the stages an episode reached are read from robosuite's
ToolHang as the episode runs, and the counts say where the others stopped."""

from pathlib import Path

import numpy as np
import pytest

from imle_agents.bench.toolhang_stages import STAGES, classify, load_toolhang_agent
from imle_gym.errors import InvalidInput

PUSHT_CKPT = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"


def outcome(*reached):
    return {"seed": 0, "steps": 700, **{s: s in reached for s in STAGES}}


def test_counts_and_the_first_stage_each_episode_missed():
    counts = classify([outcome(), outcome("frame_lifted"),
                       outcome("frame_lifted", "frame_stood", "tool_lifted"),
                       outcome("frame_lifted", "frame_stood", "tool_lifted"),
                       outcome(*STAGES)])
    assert (counts["episodes"], counts["frame_lifted"], counts["frame_stood"],
            counts["tool_lifted"], counts["hung"]) == (5, 4, 3, 3, 1)
    assert counts["stopped_before"] == {"frame_lifted": 1, "frame_stood": 1,
                                        "tool_lifted": 0, "hung": 2}


def test_an_agent_of_another_env_is_refused():
    with pytest.raises(InvalidInput, match="ToolHang state agents"):
        load_toolhang_agent(str(PUSHT_CKPT))


class ExpertAsAgent:
    """The scripted expert behind the agent API the suite drives."""

    def __init__(self, env, seed):
        from imle_gym.experts import make_expert

        self.env, self.seed = env, seed
        self.expert = make_expert("imle/ToolHang-v0")

    def reset(self):
        self.expert.reset(seed=self.seed)

    def predict(self, obs):
        return np.asarray(self.expert.act(self.env.unwrapped.expert_state()), np.float32), None


class HoldsStill:
    def __init__(self, env):
        self.env = env

    def reset(self):
        pass

    def predict(self, obs):
        return self.env.unwrapped.hold_action(), None


def test_the_expert_reaches_every_stage_and_an_idle_arm_none():
    pytest.importorskip("robosuite")
    import imle_gym
    from imle_agents.bench.toolhang_stages import episode_outcome

    env = imle_gym.make("imle/ToolHang-v0", max_episode_steps=60)
    idle = episode_outcome(HoldsStill(env), env, 0)
    assert idle["steps"] == 60 and not any(idle[s] for s in STAGES)
    env.close()
    env = imle_gym.make("imle/ToolHang-v0")
    done = episode_outcome(ExpertAsAgent(env, 0), env, 0)  # seed 0 succeeds (expert tests)
    assert all(done[s] for s in STAGES) and done["steps"] < 700
    env.close()
