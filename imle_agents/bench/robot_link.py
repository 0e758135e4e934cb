"""Robot link load test on loopback: two 96x96 cameras through ``imle serve``.

    imle bench robot-link [--quick]
    imle bench robot-link --load [--minutes 10] [--quick]

The server runs in its own process (``imle serve`` with this file's
:class:`TwoCameraDriver`: two 96x96 RGB images and a 7-value joint state per
observation, a 7-value action), the client is ``imle/RealRobot-v0``. Reported:

- lockstep round trip (request, HMAC both ways, 55 KB of images back) p50 / p99;
- real time at 10 Hz: step round trip (includes waiting for the next tick, so about
  half a period on average), observation age when it reaches the client, tick jitter;
- the highest real-time rate the link holds: rates are raised until the client gets
  fewer than 95% of the ticks or the tick jitter p99 passes 20% of the period;
- fault latencies: the watchdog past its timeout, and the error of a dead server.

``--load``: one client streams at 200 Hz in real time for ``--minutes`` while 8 more
contend for control (``reset`` and ``step``, refused ``busy``) and poll ``status``, each
in its own process: replies lost (timeouts), replies that answer none of a client's
requests, refusals by code, the streamer's step round trip percentiles, and the
server's resident memory sampled through the run.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from gymnasium import spaces

from imle_agents.bench.common import machine, markdown_table, write_results
from imle_gym.envs.real_robot import RealRobotEnv
from imle_gym.real import RobotClient, RobotConnectionError, RobotDriver

TOKEN = "benchmark-token-" + os.urandom(4).hex()


class TwoCameraDriver(RobotDriver):
    """A stand-in arm: two cameras and joint positions, no hardware."""

    def __init__(self, control_hz: float = 10.0) -> None:
        self.control_hz = float(control_hz)
        image = spaces.Box(0, 255, (96, 96, 3), np.uint8)
        self.observation_space = spaces.Dict({
            "agentview_image": image, "wrist_image": image,
            "joint_pos": spaces.Box(-np.pi, np.pi, (7,), np.float32)})
        self.action_space = spaces.Box(-np.pi, np.pi, (7,), np.float32)
        rng = np.random.default_rng(0)
        self._frames = rng.integers(0, 255, (8, 2, 96, 96, 3), dtype=np.uint8)
        self._joints = np.zeros(7, np.float32)
        self._t = 0

    def observe(self):
        frames = self._frames[self._t % len(self._frames)]
        obs = {"agentview_image": frames[0], "wrist_image": frames[1],
               "joint_pos": self._joints.copy()}
        return obs, {"timestamp": time.time()}

    def act(self, action):
        self._joints = np.asarray(action, np.float32)
        self._t += 1

    def home(self, seed=None):
        self._joints[:] = 0

    def hold(self):
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(rate: float | None,
                 watchdog_s: float = 2.0) -> tuple[subprocess.Popen, RealRobotEnv]:
    port = free_port()
    args = [sys.executable, "-m", "imle_agents.cli", "serve", "--bind", f"127.0.0.1:{port}",
            "--driver", "imle_agents.bench.robot_link:TwoCameraDriver",
            "--watchdog", str(watchdog_s), "--driver-kwargs",
            json.dumps({"control_hz": rate or 10.0})]
    if rate is None:
        args.append("--lockstep")
    env = {**os.environ, "IMLE_ROBOT_TOKEN": TOKEN}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    for _ in range(100):
        try:
            return proc, RealRobotEnv(f"127.0.0.1:{port}", token=TOKEN, timeout_s=1.0)
        except RobotConnectionError:
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read().decode()) from None
    raise RuntimeError("the server did not start")


def run(rate: float | None, steps: int) -> dict:
    proc, env = start_server(rate)
    try:
        env.reset()
        action = np.zeros(7, np.float32)
        for _ in range(5):
            env.step(action)
        rtt, age = [], []
        start = time.perf_counter()
        for _ in range(steps):
            t0 = time.perf_counter()
            env.step(action)
            rtt.append(time.perf_counter() - t0)
            age.append(time.time() - env.observation_time)
        wall = time.perf_counter() - start
        status = env.status()
        env.close()
    finally:
        proc.terminate()
        proc.wait()
    ms = 1000 * np.array(rtt)
    return {"rate": rate, "steps_per_s": steps / wall, "rtt_ms_p50": float(np.median(ms)),
            "rtt_ms_p99": float(np.percentile(ms, 99)),
            "age_ms_p50": float(np.median(age) * 1000),
            "age_ms_p99": float(np.percentile(age, 99) * 1000),
            "jitter_ms_p99": status["jitter_ms_p99"]}


def fault_latencies(repeats: int) -> dict:
    """How soon the link reacts to a dead peer (the figures the tests do not time):

    - watchdog: a controlling client stops sending mid-episode (its commands cease, as
      when its process is killed); the time from sending its last command until the
      server holds the robot, past the ``--watchdog`` timeout of 0.3 s (a second client
      polls ``status`` every 5 ms);
    - dead server: the server is killed with SIGKILL; seconds until the client's next
      step raises ``RobotConnectionError`` with ``timeout_s`` = 1 s.
    """
    watchdog, dead = [], []
    for _ in range(repeats):
        proc, env = start_server(10.0, watchdog_s=0.3)
        try:
            port = env.client.endpoint.rsplit(":", 1)[1]
            env.reset()
            for _ in range(3):
                stopped = time.monotonic()  # when the last command is sent
                env.step(np.zeros(7, np.float32))
            observer = RobotClient(f"127.0.0.1:{port}", TOKEN, timeout_s=1.0)  # status only
            while observer.request("status").fields["watchdog_trips"] == 0:
                if time.monotonic() - stopped > 10:
                    raise RuntimeError("the watchdog never tripped")
                time.sleep(0.005)
            watchdog.append(time.monotonic() - stopped - 0.3)
            observer.close()
            env.reset()
            proc.kill()
            proc.wait()
            start = time.monotonic()
            try:
                env.step(np.zeros(7, np.float32))
            except RobotConnectionError:
                dead.append(time.monotonic() - start)
            env.close()
        finally:
            proc.kill()
            proc.wait()
    return {"watchdog_past_timeout_ms": [1000 * w for w in watchdog],
            "dead_server_error_s": dead}


def _stream(port: int, results, controlling, stop) -> None:
    """The controlling client: real-time steps until ``stop`` (after the contenders)."""
    from imle_gym.real import RobotRefused

    env = RealRobotEnv(f"127.0.0.1:{port}", token=TOKEN, timeout_s=1.0)
    env.reset()
    controlling.set()  # the contenders start once the robot is taken
    rtt, lost, refused = [], 0, {}
    action = np.zeros(7, np.float32)
    began = time.monotonic()
    while not stop.is_set():
        t0 = time.perf_counter()
        try:
            env.step(action)
            rtt.append(time.perf_counter() - t0)
        except RobotConnectionError:
            lost += 1
        except RobotRefused as err:
            refused[err.code] = refused.get(err.code, 0) + 1
            env.reset()
    results.put({"role": "stream", "steps": len(rtt), "rtt": rtt, "lost": lost,
                 "refused": refused, "stale": env.client.stale_replies,
                 "seconds": time.monotonic() - began})
    env.close()


def _contend(port: int, end: float, results) -> None:
    """A client that keeps asking for control (refused ``busy``) and for the status
    until ``end`` (a ``time.monotonic()`` time, the same clock in every process)."""
    from imle_gym.real import RobotRefused

    client = RobotClient(f"127.0.0.1:{port}", TOKEN, timeout_s=1.0)
    replies, lost, codes = 0, 0, {}
    kinds = ("status", "reset", "step")
    i = 0
    while time.monotonic() < end:
        kind = kinds[i % 3]
        i += 1
        try:
            arrays = {"action": np.zeros(7, np.float32)} if kind == "step" else None
            reply = client.request(kind, {} if kind != "reset" else {"seed": None}, arrays)
            replies += 1
            if kind == "status" and "watchdog_trips" not in reply.fields:
                codes["wrong_reply"] = codes.get("wrong_reply", 0) + 1
        except RobotRefused as err:
            replies += 1
            codes[err.code] = codes.get(err.code, 0) + 1
        except RobotConnectionError:
            lost += 1
        time.sleep(0.01)
    results.put({"role": "contend", "replies": replies, "lost": lost, "codes": codes,
                 "stale": client.stale_replies})
    client.close()


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def load_test(minutes: float, n_contenders: int = 8, rate: float = 200.0) -> dict:
    import multiprocessing as mp

    proc, env = start_server(rate)
    port = int(env.client.endpoint.rsplit(":", 1)[1])
    env.close()
    seconds = minutes * 60
    results, controlling, stop = mp.Queue(), mp.Event(), mp.Event()
    streamer = mp.Process(target=_stream, args=(port, results, controlling, stop))
    memory = [(0.0, _rss_mb(proc.pid))]
    start = time.monotonic()
    contenders: list = []
    try:
        streamer.start()
        if not controlling.wait(timeout=30):
            raise RuntimeError("the streaming client never took control")
        end = time.monotonic() + seconds
        contenders = [mp.Process(target=_contend, args=(port, end, results))
                      for _ in range(n_contenders)]
        for w in contenders:
            w.start()
        while any(w.is_alive() for w in contenders) and time.monotonic() < end + 30:
            time.sleep(min(5.0, max(0.5, seconds / 20)))
            memory.append((time.monotonic() - start, _rss_mb(proc.pid)))
        stop.set()  # the streamer outlasts the contenders: none finds the robot free
        out = [results.get(timeout=30) for _ in range(n_contenders + 1)]
        for w in [streamer, *contenders]:
            w.join(timeout=10)
    finally:
        stop.set()
        proc.terminate()
        proc.wait()
    stream = next(r for r in out if r["role"] == "stream")
    contenders = [r for r in out if r["role"] == "contend"]
    ms = 1000 * np.array(stream["rtt"])
    codes: dict[str, int] = {}
    for r in contenders:
        for code, n in r["codes"].items():
            codes[code] = codes.get(code, 0) + n
    return {"minutes": minutes, "rate": rate, "contenders": n_contenders,
            "stream_steps_per_s": stream["steps"] / stream["seconds"],
            "rtt_ms_p50": float(np.median(ms)), "rtt_ms_p99": float(np.percentile(ms, 99)),
            "rtt_ms_p999": float(np.percentile(ms, 99.9)), "rtt_ms_max": float(ms.max()),
            "lost": stream["lost"] + sum(r["lost"] for r in contenders),
            "stale_replies": stream["stale"] + sum(r["stale"] for r in contenders),
            "stream_refused": stream["refused"], "contender_replies":
            sum(r["replies"] for r in contenders), "contender_codes": codes,
            "server_rss_mb": memory}


def load_report(r: dict) -> str:
    rss = [m for _, m in r["server_rss_mb"]]
    settled = rss[min(2, len(rss) - 1):]  # after start-up allocations
    refusals = ", ".join(f"{k} {v:,}" for k, v in sorted(r["contender_codes"].items()))
    rows = [[f"{r['minutes']:g} min, {r['contenders']} contenders + 1 stream at "
             f"{r['rate']:g} Hz", f"{r['stream_steps_per_s']:.1f}",
             f"{r['rtt_ms_p50']:.2f} / {r['rtt_ms_p99']:.2f} / {r['rtt_ms_p999']:.2f} / "
             f"{r['rtt_ms_max']:.1f}", str(r["lost"]), str(r["stale_replies"]),
             f"{r['contender_replies']:,} ({refusals})",
             f"{settled[0]:.1f} -> {rss[-1]:.1f} (max {max(rss):.1f})"]]
    return markdown_table(["load", "stream steps/s", "step round trip ms p50 / p99 / "
                           "p99.9 / max", "lost replies", "stale replies",
                           "contender replies (refusals)", "server RSS MB"], rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps per setting")
    parser.add_argument("--load", action="store_true",
                        help="8 contending clients and a 200 Hz stream (see the docstring)")
    parser.add_argument("--minutes", type=float, default=10.0, help="--load: its duration")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    if args.load:
        minutes = min(args.minutes, 0.2) if args.quick else args.minutes
        result = load_test(minutes)
        table = load_report(result) + (f"\n\nLoopback, server in its own process, each "
                                       f"client in its own; {machine()['cpu']}, "
                                       f"{machine()['date']}.")
        write_results(Path(args.out), "robot_link_load", table,
                      {"machine": machine(), **result})
        return
    steps = 100 if args.quick else 600
    lockstep = run(None, steps * 5)
    at_10 = run(10.0, steps)
    held, sweep = 10.0, []
    for rate in (20, 50, 100, 200, 400, 800):
        result = run(float(rate), max(steps, 2 * rate))
        sweep.append(result)
        ok = (result["steps_per_s"] >= 0.95 * rate
              and result["jitter_ms_p99"] < 0.2 * 1000 / rate)
        if not ok:
            break
        held = float(rate)
    rows = [["lockstep (as fast as asked)", f"{lockstep['steps_per_s']:,.0f}",
             f"{lockstep['rtt_ms_p50']:.2f} / {lockstep['rtt_ms_p99']:.2f}",
             f"{lockstep['age_ms_p50']:.2f} / {lockstep['age_ms_p99']:.2f}", "-"]]
    for r in [at_10, *sweep]:
        rows.append([f"real time {r['rate']:g} Hz", f"{r['steps_per_s']:,.1f}",
                     f"{r['rtt_ms_p50']:.2f} / {r['rtt_ms_p99']:.2f}",
                     f"{r['age_ms_p50']:.2f} / {r['age_ms_p99']:.2f}",
                     f"{r['jitter_ms_p99']:.2f}"])
    table = markdown_table(["setting", "steps/s", "step round trip ms p50 / p99",
                            "obs age ms p50 / p99", "tick jitter ms p99"], rows)
    faults = fault_latencies(3 if args.quick else 10)
    table += ("\n\nFaults: the watchdog held the robot "
              f"{np.median(faults['watchdog_past_timeout_ms']):.0f} ms (median; max "
              f"{max(faults['watchdog_past_timeout_ms']):.0f} ms) after its 0.3 s timeout; "
              "a step after the server was killed raised RobotConnectionError after "
              f"{np.median(faults['dead_server_error_s']):.2f} s (timeout_s = 1).")
    table += (f"\n\nHighest real-time rate held: {held:g} Hz. Two 96x96 RGB cameras + 7 "
              f"joints per observation, loopback, server in its own process; {steps} steps "
              f"per setting; {machine()['cpu']}, {machine()['date']}.")
    write_results(Path(args.out), "robot_link", table,
                  {"machine": machine(), "lockstep": lockstep, "real_time_10hz": at_10,
                   "sweep": sweep, "highest_rate_held_hz": held, "faults": faults})


if __name__ == "__main__":
    main()
