"""Recording demos through imle/RealRobot-v0: expert episodes, a recording cut short or
killed keeps every finished episode, `imle record` from a sim."""

import signal
import subprocess
import sys

import pytest

from tests.imle_gym.robot_proxy import TOKEN, connect


# -- recording -------------------------------------------------------------------------
def test_record_expert_demos_through_the_proxy(serve, tmp_path):
    from imle_gym import demos
    from imle_gym.demos.store import DemoWriter
    from imle_gym.real.record import ExpertTeleop, record

    server = serve()
    env = connect(server)
    info = env.server_info
    writer = DemoWriter(tmp_path / "rec.hdf5", info["env_id"], info["env_kwargs"])
    answers = iter([False, True, True])  # discard the first attempt
    summaries = record(env, ExpertTeleop("imle/PushT-v0"), writer, n_episodes=2,
                       keep=lambda i, s: next(answers), seed=100, obs_type=info["obs_key"])
    writer.close()
    env.close()
    assert [s["kept"] for s in summaries] == [False, True, True]
    data = demos.load(tmp_path / "rec.hdf5")
    assert len(data) == 2 and data.env_id == "imle/PushT-v0"
    assert data.episodes[0].obs["state"].shape[1] == 5
    assert all(e.attrs["success"] for e in data.episodes)


def test_interrupted_recording_keeps_finished_episodes(serve, tmp_path):
    from imle_gym import demos
    from imle_gym.demos.store import DemoWriter
    from imle_gym.real.record import ExpertTeleop, record

    server = serve()
    env = connect(server)
    writer = DemoWriter(tmp_path / "rec.hdf5", "imle/PushT-v0")

    def keep(attempt, summary):
        if attempt == 1:
            raise KeyboardInterrupt
        return True

    with pytest.raises(KeyboardInterrupt):
        record(env, ExpertTeleop("imle/PushT-v0"), writer, 3, keep, seed=0, obs_type="state")
    writer.abort()
    env.close()
    assert len(demos.load(writer.partial)) == 1


def test_record_command_writes_a_demo_file_from_a_sim(serve, tmp_path, capsys):
    from imle_agents.cli import main
    from imle_gym import demos

    server = serve()
    out = tmp_path / "rec.hdf5"
    main(["record", "--robot", server.endpoint, "--token", TOKEN, "--teleop", "expert",
          "-n", "1", "--yes", "--seed", "0", "-o", str(out)])
    assert "kept 1 of 1" in capsys.readouterr().out
    data = demos.load(out)
    assert data.env_id == "imle/PushT-v0" and len(data) == 1
    assert TOKEN.encode() not in out.read_bytes()  # the secret never lands in a recording
    with pytest.raises(SystemExit):  # nothing is overwritten silently
        main(["record", "--robot", server.endpoint, "--token", TOKEN, "--teleop", "expert",
              "-n", "1", "--yes", "-o", str(out)])
    assert len(demos.load(out)) == 1
    connect(server).close()  # the refused run left the robot free


def test_a_recording_killed_mid_episode_keeps_every_kept_episode(serve, tmp_path):
    """SIGKILL (no handler runs) while the third episode is being recorded: the .partial
    file loads, with every episode that was kept before it, whole."""
    from imle_gym import demos

    server = serve()
    out = tmp_path / "rec.hdf5"
    command = [sys.executable, "-u", "-m", "imle_agents.cli", "record", "--robot",
               server.endpoint, "--token", TOKEN, "--teleop", "expert", "-n", "50", "--yes",
               "--seed", "0", "-o", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        kept = 0
        for line in proc.stdout:  # "episode 2: ... kept": episode 1 is on disk by then
            kept += line.rstrip().endswith(": kept")
            if kept == 2:
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL and not out.exists()
    data = demos.load(out.with_name(out.name + ".partial"))
    assert 1 <= len(data) <= 3
    for episode in data.episodes:
        assert episode.attrs["success"] and len(episode.actions) == len(episode.obs["state"])
