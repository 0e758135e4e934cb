"""imle/RealRobot-v0 when things go wrong: wrong tokens and versions, a client taking
over, malformed, mutated and eavesdropped traffic, a killed server or client, the
watchdog."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from imle_gym.envs.real_robot import RealRobotEnv
from imle_gym.errors import InvalidInput
from imle_gym.real import (
    RobotConnectionError,
    RobotRefused,
    protocol,
)
from imle_gym.real.server import PLAIN_ERROR
from tests.conftest import wait_until
from tests.imle_gym.robot_proxy import TOKEN, connect, free_port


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
