"""LeRobot's robots and teleoperators behind our robot link, with LeRobot's own classes:
``lerobot-robot-dummy`` (a robot that needs no hardware) served by ``imle serve --driver
lerobot:dummy_follower``, and a LeRobot ``Teleoperator`` defined here recording through
``imle record --teleop lerobot:TYPE``. Runs in the LeRobot venv (README.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

pytest.importorskip("lerobot")
pytest.importorskip("lerobot_robot_dummy")

from lerobot.teleoperators import Teleoperator, TeleoperatorConfig  # noqa: E402

from imle_gym.envs.real_robot import RealRobotEnv  # noqa: E402
from imle_gym.errors import InvalidInput  # noqa: E402
from imle_gym.real import load_driver  # noqa: E402
from tests.conftest import wait_until  # noqa: E402

TOKEN = "test-token-0123"
MOTORS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_yaw",
          "wrist_roll", "gripper"]
LIMITS = {f"{m}.pos": [-100, 100] for m in MOTORS}


@TeleoperatorConfig.register_subclass("imle_test_leader")
@dataclass
class ScriptedLeaderConfig(TeleoperatorConfig):
    amplitude: float = 10.0


class ScriptedLeader(Teleoperator):
    """A leader arm that moves every joint along a sine (LeRobot's Teleoperator API)."""

    config_class = ScriptedLeaderConfig
    name = "imle_test_leader"

    def __init__(self, config: ScriptedLeaderConfig):
        super().__init__(config)
        self.config, self.t, self._connected = config, 0, False

    @property
    def action_features(self) -> dict:
        return {f"{m}.pos": float for m in MOTORS}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_action(self) -> dict:
        self.t += 1
        return {f"{m}.pos": self.config.amplitude * np.sin(0.3 * self.t + i)
                for i, m in enumerate(MOTORS)}

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        self._connected = False


@pytest.fixture
def served(robot_servers):
    """Serve lerobot-robot-dummy with the given driver options."""

    def start(**options):
        return robot_servers(load_driver("lerobot:dummy_follower", silent=True, **options),
                             TOKEN)

    return start


def test_a_lerobot_robot_passes_check_env_through_the_proxy(served):
    from gymnasium.utils.env_checker import check_env

    server = served(action_limits=LIMITS, max_episode_steps=20)
    env = RealRobotEnv(server.endpoint, token=TOKEN)
    assert env.observation_space.shape == (7,) and env.action_space.shape == (7,)
    check_env(env, skip_render_check=True)
    assert env.server_info["action_names"] == [f"{m}.pos" for m in MOTORS]
    env.close()


def test_the_watchdog_holds_a_lerobot_robot_where_it_is_and_steps_are_capped(robot_servers):
    """The sim's safety layer on a LeRobot robot: a silent controller trips the watchdog,
    which commands the position the robot reports; each step's change is capped."""
    driver = load_driver("lerobot:dummy_follower", silent=True, action_limits=LIMITS)
    pose = {f"{m}.pos": 5.0 * i for i, m in enumerate(MOTORS)}
    sent = []
    driver.robot.get_observation = lambda: dict(pose)  # a robot that stands at ``pose``
    driver.robot.send_action = lambda action: sent.append(dict(action)) or action
    server = robot_servers(driver, TOKEN, lockstep=False, watchdog_s=0.2,
                           max_relative_target=10.0)
    env = RealRobotEnv(server.endpoint, token=TOKEN)
    env.reset(seed=0)
    env.step(np.full(7, 90.0, np.float32))  # 90 from a held pose of 0..30: capped at +10
    assert wait_until(lambda: server.stats.watchdog_trips > 0)
    moved = [a for a in sent if a != pose]
    assert moved and all(v - pose[k] <= 10.0 + 1e-4 for a in moved for k, v in a.items())
    assert sent[-1] == pose and env.status()["held"]  # held where the robot reports it is
    env.close()


def test_limits_come_from_a_file_and_clip_actions(served, tmp_path):
    import json

    (tmp_path / "limits.json").write_text(json.dumps({**LIMITS, "gripper.pos": [0, 50]}))
    server = served(action_limits=str(tmp_path / "limits.json"), max_episode_steps=5)
    env = RealRobotEnv(server.endpoint, token=TOKEN)
    assert env.action_space.high[-1] == 50 and env.action_space.low[0] == -100
    env.close()


def test_a_missing_action_limit_is_refused_by_name():
    with pytest.raises(InvalidInput,
                       match=r"no action limits for \['gripper.pos'\].*action_limits="):
        load_driver("lerobot:dummy_follower", silent=True,
                    action_limits={k: v for k, v in LIMITS.items() if k != "gripper.pos"})


def test_a_robot_type_not_installed_is_one_line_naming_the_package(capsys):
    from imle_agents.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", "--driver", "lerobot:so999_follower", "--token", TOKEN])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "no LeRobot robot type 'so999_follower'" in err and "dummy_follower" in err
    assert "pip install lerobot_robot_so999_follower" in err


def test_two_episodes_recorded_from_a_lerobot_teleoperator(served, tmp_path, capsys):
    from imle_agents.cli import main
    from imle_gym import demos

    server = served(action_limits=LIMITS)
    main(["record", "--robot", server.endpoint.split("//")[-1], "--token", TOKEN,
          "--teleop", "lerobot:imle_test_leader", "--teleop-option", "amplitude=20",
          "--episode-steps", "6", "-n", "2", "--yes", "-o", str(tmp_path / "rec.hdf5")])
    assert "kept 2 of 2 episodes" in capsys.readouterr().out
    data = demos.load(tmp_path / "rec.hdf5")
    assert len(data) == 2 and data.env_id == "imle/RealRobot-v0"
    first = data.episodes[0]
    assert first.actions.shape == (6, 7) and first.obs["state"].shape == (6, 7)
    np.testing.assert_allclose(first.actions[0], 20 * np.sin(0.3 + np.arange(7)), rtol=1e-5)
