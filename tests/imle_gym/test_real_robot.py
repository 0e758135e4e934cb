"""imle/RealRobot-v0 against a SimDriver server on loopback: API, safety, faults, recording."""

import os
import signal
import socket
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import zmq

import imle_gym
from imle_gym.envs.real_robot import RealRobotEnv
from imle_gym.errors import InvalidInput
from imle_gym.real import (
    RobotConnectionError,
    RobotRefused,
    SafetyLimits,
    SimDriver,
    UnsafeAction,
    protocol,
)
from imle_gym.real.server import PLAIN_ERROR
from tests.conftest import wait_until

TOKEN = "test-token-0123"


@pytest.fixture
def serve(robot_servers):
    """Start SimDriver servers in threads; stop them after the test."""

    def start(**kwargs):
        driver = kwargs.pop("driver", None) or SimDriver("imle/PushT-v0")
        return robot_servers(driver, TOKEN, **kwargs)

    return start


def connect(server, **kwargs) -> RealRobotEnv:
    return RealRobotEnv(server.endpoint, token=kwargs.pop("token", TOKEN), **kwargs)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- protocol --------------------------------------------------------------------------
def test_messages_round_trip_and_refuse_tampering_and_replay():
    token = b"k" * 16
    image = np.arange(96 * 96 * 3, dtype=np.uint8).reshape(96, 96, 3)
    frames = protocol.encode(token, "step", {"x": 1}, {"image": image, "a": np.ones(2)})
    message = protocol.decode(token, frames)
    assert message.kind == "step" and message.fields == {"x": 1}
    np.testing.assert_array_equal(message.arrays["image"], image)
    with pytest.raises(protocol.ProtocolError, match="authentication"):
        protocol.decode(b"other-token-xx", frames)
    altered = list(frames)
    altered[1] = bytes(len(frames[1]))
    with pytest.raises(protocol.ProtocolError, match="authentication"):
        protocol.decode(token, altered)
    cache = protocol.NonceCache()
    cache.check(message.nonce)
    with pytest.raises(protocol.ProtocolError, match="replayed"):
        cache.check(message.nonce)
    with pytest.raises(TypeError, match="dtype"):
        protocol.encode(token, "step", arrays={"o": np.array([object()])})


def test_a_token_is_required(monkeypatch):
    monkeypatch.delenv(protocol.TOKEN_ENV, raising=False)
    with pytest.raises(ValueError, match="IMLE_ROBOT_TOKEN"):
        protocol.resolve_token(None)


# -- the env ---------------------------------------------------------------------------
def test_passes_gymnasium_and_sb3_env_checkers(serve):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    server = serve()
    env = connect(server)
    check_env(env)
    sb3_check_env(env)
    env.close()


def test_gymnasium_check_env_with_its_defaults_on_the_registered_env(serve):
    """check_env makes more envs from the spec (render and close checks) while the first
    is open: each takes over, and the first takes control back when they have left."""
    from gymnasium.utils.env_checker import check_env

    server = serve()
    env = gym.make("imle/RealRobot-v0", address=server.endpoint, token=TOKEN)
    check_env(env.unwrapped)
    env.reset(seed=0)  # the checker's envs closed: the first env controls again
    env.step(env.action_space.sample())
    env.close()


def test_registered_id_and_dict_observations(serve):
    server = serve(driver=SimDriver("imle/PushT-v0", obs_type="pixels_agent_pos"))
    env = imle_gym.make("imle/RealRobot-v0", address=server.endpoint, token=TOKEN)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.observation_time is not None
    env.close()


def test_expert_through_the_proxy_matches_the_env_exactly(serve):
    from imle_gym.experts import make_expert

    server = serve()
    proxy = connect(server)
    direct = imle_gym.make("imle/PushT-v0")
    expert = make_expert("imle/PushT-v0")
    for seed in (100000, 100001):
        rewards = []
        for env in (direct, proxy):
            obs, _ = env.reset(seed=seed)
            expert.reset(seed=seed)
            total, done = [], False
            while not done:
                action = np.asarray(expert.act(obs), np.float32)  # the action space dtype
                obs, reward, terminated, truncated, _ = env.step(action)
                total.append(reward)
                done = terminated or truncated
            rewards.append(total)
        assert rewards[0] == rewards[1]
    proxy.close()


def test_trained_agent_scores_the_same_through_the_proxy(serve, pusht_demos):
    from imle_agents import IMLEAgent
    from imle_agents.evaluation import evaluate

    server = serve()
    agent = IMLEAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=0, backbone="mlp",
                      mlp_hidden=(64, 64), batch_size=32)
    agent.learn(pusht_demos.subset(5), n_steps=20)
    kwargs = {"address": server.endpoint, "token": TOKEN}
    via_proxy = evaluate(agent, "imle/RealRobot-v0", n_episodes=2, n_envs=1, env_kwargs=kwargs,
                         deterministic=True, progress_bar=False)
    direct = evaluate(agent, "imle/PushT-v0", n_episodes=2, n_envs=1, env_kwargs={},
                      deterministic=True, progress_bar=False)
    np.testing.assert_array_equal(via_proxy.scores, direct.scores)


def test_real_time_mode_paces_steps_and_measures_jitter(serve):
    server = serve(lockstep=False)
    env = connect(server)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(5):
        env.step(env.action_space.sample())
    assert time.perf_counter() - start > 0.3  # 10 Hz: about 0.5 s
    status = env.status()
    assert status["ticks"] >= 5 and status["steps"] >= 5
    assert 0 <= status["jitter_ms_p50"] <= status["jitter_ms_p99"]  # measured (figures: bench)
    env.close()


# -- safety ----------------------------------------------------------------------------
def test_safety_limits_clip_cap_and_refuse():
    from gymnasium import spaces

    limits = SafetyLimits(spaces.Box(0, 512, (2,), np.float32), max_relative_target=10)
    np.testing.assert_allclose(limits.apply([600, -5], previous=None), [512, 0])
    np.testing.assert_allclose(limits.apply([300, 100], previous=np.array([100, 95.0])),
                               [110, 100])
    for bad in ([np.nan, 1], [np.inf, 1], [1, 2, 3]):
        with pytest.raises(UnsafeAction):
            limits.apply(bad, previous=None)
    assert limits.counters() == {"clipped": 1, "rate_limited": 1, "refused": 3}


def test_server_refuses_nan_and_caps_jumps(serve):
    server = serve(max_relative_target=5.0)
    env = connect(server)
    obs, _ = env.reset(seed=0)
    with pytest.raises(RobotRefused, match="NaN") as err:
        env.step(np.array([np.nan, 1.0], np.float32))
    assert err.value.code == "bad_action"
    obs, *_ = env.step(np.array([511.0, 511.0], np.float32))  # far away: capped
    status = env.status()
    assert status["safety"]["rate_limited"] == 1
    env.close()


def test_emergency_stop_latches_until_explicitly_cleared(serve, caplog):
    server = serve()
    env = connect(server)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.emergency_stop()
    for call in (lambda: env.step(env.action_space.sample()), lambda: env.reset(seed=0)):
        with pytest.raises(RobotRefused) as err:  # a reset would move the robot: refused too
            call()
        assert err.value.code == "estop"
    assert env.status()["estopped"] and server.driver.held
    with caplog.at_level("WARNING", logger="imle_gym.real"):
        env.clear_emergency_stop()
    assert "emergency stop cleared by client" in caplog.text
    with pytest.raises(RobotRefused, match="call reset"):  # cleared, but nothing moves yet
        env.step(env.action_space.sample())
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()


# -- faults ----------------------------------------------------------------------------
def test_wrong_token_is_refused_and_the_server_stays_up(serve):
    server = serve()
    with pytest.raises(RobotRefused, match="authentication") as err:
        connect(server, token="not-the-token")
    assert err.value.code == "auth"
    env = connect(server)
    env.reset(seed=0)
    env.close()


def test_another_protocol_version_is_refused_by_name(serve):
    import json

    server = serve()
    token = TOKEN.encode()
    header = json.loads(protocol.encode(token, "hello")[0])
    header["v"] = protocol.PROTOCOL_VERSION + 1
    body = [json.dumps(header).encode()]
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.endpoint)
    sock.send_multipart(body + [protocol._tag(token, body)])
    assert sock.poll(2000)
    marker, code, text = sock.recv_multipart()
    sock.close()
    assert code == b"version" and b"install the same imle-policy" in text


def test_a_new_client_takes_over_and_the_first_is_told_it_was_preempted(serve, caplog):
    server = serve()
    first = connect(server)
    first.reset(seed=0)
    first.step(first.action_space.sample())
    with caplog.at_level("WARNING", logger="imle_gym.real"):
        second = connect(server)
    assert "takes control over" in caplog.text
    assert server.driver.held  # the handover holds the robot
    for call in (lambda: first.step(first.action_space.sample()), lambda: first.reset(seed=0)):
        with pytest.raises(RobotRefused) as err:
            call()
        assert err.value.code == "preempted"
    with pytest.raises(RobotRefused, match="call reset"):  # the episode ended at the handover
        second.step(second.action_space.sample())
    second.reset(seed=0)
    second.step(second.action_space.sample())
    second.close()
    first.reset(seed=0)  # nobody controls now: the first takes control back
    first.step(first.action_space.sample())
    third = connect(server)
    first.close()  # a preempted client's close leaves the new controller alone
    third.reset(seed=0)
    third.step(third.action_space.sample())
    third.close()


def test_fuzzed_malformed_and_oversized_messages_leave_the_server_up(serve):
    server = serve(max_message_bytes=2**20)
    ctx = zmq.Context.instance()
    rng = np.random.default_rng(0)
    token = TOKEN.encode()
    good = protocol.encode(token, "status")
    cases = [[rng.bytes(int(rng.integers(0, 200))) for _ in range(int(rng.integers(1, 5)))]
             for _ in range(150)]
    cases += [[good[0]], good[:1] + [b"\x00" * 32],  # no tag; a wrong tag
              protocol.encode(token, "status")[:1] + good[1:],  # another message's tag
              good]  # a replay of a message the server sees below
    header = b'{"v": 1, "kind": "step", "nonce": "n1", "time": 0, "fields": {}, ' \
             b'"arrays": [{"name": "a", "dtype": "object", "shape": [1000000000]}]}'
    forged = [header, b"x"]
    cases.append(forged + [protocol._tag(token, forged)])  # authentic but lying header
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.endpoint)
    sock.send_multipart(good)
    assert sock.poll(2000)
    sock.recv_multipart()
    for frames in cases:
        sock.send_multipart(frames)
    big = ctx.socket(zmq.DEALER)
    big.setsockopt(zmq.LINGER, 0)
    big.connect(server.endpoint)
    big.send_multipart(protocol.encode(token, "step", arrays={"a": np.zeros(2**19)}))
    time.sleep(0.5)
    refusals = 0
    while sock.poll(200):
        reply = sock.recv_multipart()
        refusals += reply[0] == b"IMLE-ERROR"
    assert refusals >= 100  # every multi-frame garbage message was answered with a refusal
    assert not big.poll(300)  # the oversized one was dropped by the transport
    sock.close()
    big.close()
    env = connect(server)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()


def _serve_subprocess(port: int, *extra: str) -> subprocess.Popen:
    env = {**os.environ, protocol.TOKEN_ENV: TOKEN}
    proc = subprocess.Popen([sys.executable, "-m", "imle_agents.cli", "serve", "--bind",
                             f"127.0.0.1:{port}", *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            env = RealRobotEnv(f"127.0.0.1:{port}", token=TOKEN, timeout_s=1.0)
            env.close()
            return proc
        except RobotConnectionError:
            if proc.poll() is not None:
                raise RuntimeError(proc.stdout.read()) from None
    raise RuntimeError("imle serve did not come up")


def test_server_killed_mid_episode_raises_a_clear_error_quickly():
    port = free_port()
    proc = _serve_subprocess(port, "--lockstep")
    try:
        env = RealRobotEnv(f"127.0.0.1:{port}", token=TOKEN, timeout_s=1.0)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        with pytest.raises(RobotConnectionError, match="imle serve"):  # latency: bench
            env.step(env.action_space.sample())
        env.close()
    finally:
        proc.kill()


def test_a_script_whose_server_died_exits_without_calling_close():
    """A user script that never closes its env, and holds it in a reference cycle (as
    tracebacks, closures and notebooks do), ends when the script ends."""
    port = free_port()
    proc = _serve_subprocess(port, "--lockstep")
    code = ("import sys, gymnasium as gym, imle_gym\n"
            f"env = gym.make('imle/RealRobot-v0', address='127.0.0.1:{port}', "
            f"token={TOKEN!r}, timeout_s=1.0)\n"
            "env.reset(seed=2)\n"
            "class Cycle: pass\n"
            "keep = Cycle(); keep.self = keep; keep.env = env\n"
            "print('ready', flush=True)\n"
            "sys.stdin.readline()\n"
            "keep.env.step(keep.env.action_space.sample())\n")
    client = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert client.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        client.stdin.write("go\n")
        client.stdin.flush()
        try:
            client.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("the client process did not exit after its server died")
        assert "RobotConnectionError" in client.stderr.read()
    finally:
        client.kill()
        proc.kill()


def test_client_killed_mid_episode_trips_the_watchdog(serve):
    server = serve(lockstep=False, watchdog_s=0.3, lease_s=1.0)
    code = (f"from imle_gym.envs.real_robot import RealRobotEnv\n"
            f"env = RealRobotEnv({server.endpoint!r}, token={TOKEN!r})\n"
            "env.reset(seed=0)\n"
            "for _ in range(3): env.step(env.action_space.sample())\n"
            "print('stepping', flush=True)\n"
            "while True: env.step(env.action_space.sample())\n")
    client = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert client.stdout.readline().strip() == "stepping"
    client.send_signal(signal.SIGKILL)
    client.wait()
    assert wait_until(lambda: server.stats.watchdog_trips > 0)
    assert server.stats.watchdog_trips == 1  # its latency is measured by the robot-link bench
    assert server.driver.held
    assert wait_until(lambda: server.controller is None)  # the lease ran out: free again
    env = connect(server)
    env.reset(seed=0)
    env.close()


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


def connect_and_step(address: str, server_key) -> None:
    env = RealRobotEnv(address, token=TOKEN, server_key=server_key)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()


def relayed_bytes(endpoint: str, use) -> bytes:
    """Run ``use(relay_address)`` through a TCP relay to ``endpoint``; every byte that
    crossed it, both ways."""
    import threading

    host, port = endpoint.rsplit("//", 1)[-1].rsplit(":", 1)
    listener = socket.create_server(("127.0.0.1", 0))
    seen: list[bytes] = []

    def pump(src, dst):
        try:
            while chunk := src.recv(65536):
                seen.append(chunk)
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            dst.close()

    def accept():
        client, _ = listener.accept()
        upstream = socket.create_connection((host, int(port)))
        for a, b in ((client, upstream), (upstream, client)):
            threading.Thread(target=pump, args=(a, b), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    use(f"127.0.0.1:{listener.getsockname()[1]}")
    listener.close()
    return b"".join(seen)


def test_a_curve_server_talks_only_to_clients_given_its_key(serve, tmp_path, capsys):
    from imle_agents.cli import main
    from imle_gym.real.client import RobotConnectionError

    main(["curve-keys", str(tmp_path / "keys")])
    assert "server.key_secret" in capsys.readouterr().out
    secret = tmp_path / "keys" / "server.key_secret"
    assert secret.stat().st_mode & 0o077 == 0  # the secret half is its owner's alone
    with pytest.raises(SystemExit):  # keys are never replaced silently
        main(["curve-keys", str(tmp_path / "keys")])
    assert "exists; pass --overwrite" in capsys.readouterr().err
    server = serve(curve=tmp_path / "keys")
    assert server.encrypted
    env = connect(server, server_key=tmp_path / "keys" / "server.key")
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    # What travels: a relay between client and server records the bytes. In the clear the
    # messages' JSON headers are on the wire; with CURVE they are not.
    for key, plain in ((tmp_path / "keys" / "server.key", False), (None, True)):
        target = server if key else serve()
        wire = relayed_bytes(target.endpoint, lambda address, k=key: connect_and_step(address, k))
        assert (b'"kind"' in wire) == plain and len(wire) > 1000
    with pytest.raises(RobotConnectionError, match="--curve answers only clients"):
        connect(server, timeout_s=1.0)  # no key: the handshake never completes
    with pytest.raises(InvalidInput, match="imle curve-keys"):
        connect(server, server_key=tmp_path / "nowhere.key")


def test_random_frames_and_mutated_messages_are_each_refused_with_a_code(serve):
    """Property-based (hypothesis): any frames, and any mutation of a valid message (a
    flipped byte, a cut, a dropped, repeated or swapped frame), get a refusal that names
    its code; the server stays up and a client's next request is answered."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    server = serve()
    token = TOKEN.encode()
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.endpoint)
    codes = {c.encode() for c in protocol.PROTOCOL_CODES}

    def valid(kind: str, seed: int) -> list[bytes]:
        arrays = {"a": np.random.default_rng(seed).normal(size=2)} if kind == "step" else {}
        return protocol.encode(token, kind, {"seed": seed}, arrays)

    def mutate(frames: list[bytes], how: str, at: int, byte: int) -> list[bytes]:
        frames, i = list(frames), at % len(frames)
        if how == "flip" and frames[i]:
            j = byte % len(frames[i])
            frames[i] = frames[i][:j] + bytes([frames[i][j] ^ 0xFF]) + frames[i][j + 1:]
        elif how == "cut" and frames[i]:  # strictly shorter
            frames[i] = frames[i][: byte % len(frames[i])]
        elif how == "drop" and len(frames) > 1:
            del frames[i]
        elif how == "repeat":
            frames.insert(i, frames[i])
        elif how == "swap" and len(frames) > 1:
            frames[i], frames[i - 1] = frames[i - 1], frames[i]
        else:
            frames[i] = frames[i] + b"\x00"
        return frames

    messages = st.one_of(
        st.lists(st.binary(max_size=300), min_size=1, max_size=5),
        st.builds(mutate, st.builds(valid, st.sampled_from(["status", "step", "reset"]),
                                    st.integers(0, 10**6)),
                  st.sampled_from(["flip", "cut", "drop", "repeat", "swap", "append"]),
                  st.integers(0, 50), st.integers(0, 10**6)))

    @settings(max_examples=150, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(messages)
    def refused(frames):
        sock.send_multipart(frames)
        assert sock.poll(5000), "no answer: the server went quiet"
        reply = sock.recv_multipart()
        assert reply[0] == PLAIN_ERROR and reply[1] in codes, reply[:2]

    refused()
    env = connect(server)  # a valid client is still served
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    sock.close()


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


def test_watchdog_holds_a_lockstep_robot_too(serve):
    server = serve(watchdog_s=0.2)
    env = connect(server)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert not env.status()["held"]
    assert wait_until(lambda: server.stats.watchdog_trips > 0)
    status = env.status()
    assert status["held"] and status["watchdog_trips"] == 1  # held once, not again
    env.step(env.action_space.sample())  # a new command moves again
    env.close()
