"""``imle bench ur3-failures``: an episode's outcome is read from the env as it ended, and
the classes count what the docs say they count."""

from pathlib import Path

import numpy as np
import pytest

import imle_gym
from imle_agents.bench.ur3_failures import classify, episode_outcome, load_ur3_agent
from imle_gym.errors import InvalidInput
from imle_gym.experts import make_expert

PUSHT_CKPT = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"


class ExpertAsAgent:
    """The scripted expert behind the agent API the suite drives."""

    def __init__(self, seed):
        self.expert, self.seed = make_expert("imle/UR3BlockPush-v0"), seed

    def reset(self):
        self.expert.reset(seed=self.seed)

    def predict(self, obs):
        return self.expert.act(obs), None


class HoldsStill:
    def reset(self):
        pass

    def predict(self, obs):
        return obs[:2].copy(), None


def test_outcomes_of_an_expert_and_of_an_agent_that_never_moves():
    env = imle_gym.make("imle/UR3BlockPush-v0")
    placed = episode_outcome(ExpertAsAgent(100000), env, 100000)
    assert placed["goals"] == 2 and np.all(placed["moved"] > 0.05)
    idle = episode_outcome(HoldsStill(), env, 100000)
    assert idle["goals"] == 0 and np.all(idle["moved"] < 1e-3)
    counts = classify([placed, idle])
    assert counts == {"episodes": 2, "both": 1, "one": 0, "none": 1, "none_pushed_short": 0,
                      "none_tip_in_goal_row": 0, "none_untouched": 1}


def test_a_push_that_left_its_block_short_with_the_tip_among_the_goals_is_counted():
    lost = {"seed": 0, "goals": 0, "moved": np.array([0.12, 0.0]),
            "to_goal": np.array([0.09, 0.15]), "tip": np.array([0.0, 0.34])}
    placed_short = dict(lost, goals=1)  # counted among the one-goal episodes only
    counts = classify([lost, placed_short])
    assert (counts["none"], counts["one"], counts["none_pushed_short"],
            counts["none_tip_in_goal_row"], counts["none_untouched"]) == (1, 1, 1, 1, 0)


def test_an_agent_of_another_env_is_refused():
    with pytest.raises(InvalidInput, match="UR3 state agents"):
        load_ur3_agent(str(PUSHT_CKPT))


def test_an_interrupted_run_writes_the_episodes_that_finished(tmp_path, monkeypatch, capsys):
    from imle_agents.bench import ur3_failures

    played = []

    def one_then_ctrl_c(agent, env, seed):
        if played:
            raise KeyboardInterrupt
        played.append(seed)
        return episode_outcome(agent, env, seed)

    monkeypatch.setattr(ur3_failures, "load_ur3_agent", lambda path: HoldsStill())
    monkeypatch.setattr(ur3_failures, "episode_outcome", one_then_ctrl_c)
    monkeypatch.setattr("sys.argv", ["ur3-failures", "a.zip", "b.zip", "--episodes", "5",
                                     "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as stop:
        ur3_failures.main()
    assert stop.value.code == 130  # a script sees that it did not finish
    assert "run the command again" in capsys.readouterr().err
    table = (tmp_path / "ur3_failures.md").read_text()
    assert "interrupted: 1 of 5" in table and "b.zip" not in table


def test_a_run_interrupted_before_any_episode_writes_nothing(tmp_path, monkeypatch, capsys):
    from imle_agents.bench import ur3_failures

    def ctrl_c(agent, env, seed):
        raise KeyboardInterrupt

    monkeypatch.setattr(ur3_failures, "load_ur3_agent", lambda path: HoldsStill())
    monkeypatch.setattr(ur3_failures, "episode_outcome", ctrl_c)
    monkeypatch.setattr("sys.argv", ["ur3-failures", "a.zip", "--episodes", "5",
                                     "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as stop:
        ur3_failures.main()
    assert stop.value.code == 130
    assert "nothing written" in capsys.readouterr().err
    assert not (tmp_path / "ur3_failures.md").exists()
