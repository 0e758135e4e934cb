"""``imle serve``: the control loop next to the robot, behind an authenticated socket.

One thread owns the driver and a ZeroMQ ROUTER socket. Clients (``imle/RealRobot-v0``,
``imle record``) send requests; one of them at a time holds control, and a newly
connecting client takes control over (the robot is held, the old client's next request
is refused with ``preempted``). Every command passes
:class:`~imle_gym.real.safety.SafetyLimits`; a watchdog calls ``driver.hold()`` when the
controlling client goes quiet; an emergency stop latches until a controlling client
clears it with an explicit, logged ``clear_estop`` request (a reset does not clear it).
All timeouts run on the monotonic clock, so a step of the wall clock cannot trip or
suppress them.

Two timings:

- real time (the default): the loop ticks at ``driver.control_hz``, applying the newest
  command each tick; a ``step`` is answered with the observation after the next tick,
  so the client is paced by the robot. Tick jitter is measured and reported by ``status``.
- lockstep (sim drivers): each ``step`` request steps the driver once, as fast as asked.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import zmq

from imle_gym.real import protocol
from imle_gym.real.curve import secure_server
from imle_gym.real.driver import RobotDriver
from imle_gym.real.safety import SafetyLimits, UnsafeAction
from imle_gym.spaces_json import space_to_dict

log = logging.getLogger("imle_gym.real")

PLAIN_ERROR = b"IMLE-ERROR"  # first frame of an unauthenticated refusal
MAX_MESSAGES_PER_TICK = 64


@dataclass
class ServerStats:
    messages: int = 0
    steps: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    watchdog_trips: int = 0
    estops: int = 0
    ticks: int = 0
    tick_lateness: deque = field(default_factory=lambda: deque(maxlen=10_000))  # seconds

    def refuse(self, code: str) -> None:
        self.refused[code] = self.refused.get(code, 0) + 1

    def as_dict(self) -> dict:
        late = np.abs(np.array(self.tick_lateness or [0.0])) * 1000
        return {"messages": self.messages, "steps": self.steps, "refused": dict(self.refused),
                "watchdog_trips": self.watchdog_trips, "estops": self.estops,
                "ticks": self.ticks,
                "jitter_ms_p50": float(np.percentile(late, 50)),
                "jitter_ms_p99": float(np.percentile(late, 99))}


class Refusal(Exception):
    """A request the server answers with an error code and message."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


class RobotServer:
    """Serve ``driver`` on ``bind`` (``host:port``; loopback unless told otherwise).

    :param token: the shared secret (or ``$IMLE_ROBOT_TOKEN``); never logged.
    :param lockstep: step once per request instead of at the driver's rate.
    :param watchdog_s: hold the robot when the controller sends nothing for this long.
    :param lease_s: give control up when the controller is silent for this long, so
        another client may take over.
    :param max_relative_target: cap on the change of each action value per step.
    :param curve: encrypt the link with this CURVE key pair (a ``server.key_secret``
        file or its folder, made by ``imle curve-keys``; :mod:`~imle_gym.real.curve`).
    """

    def __init__(self, driver: RobotDriver, bind: str = f"127.0.0.1:{protocol.DEFAULT_PORT}",
                 token: str | None = None, lockstep: bool = False, watchdog_s: float = 0.5,
                 lease_s: float = 10.0, max_relative_target: float | None = None,
                 max_message_bytes: int = protocol.MAX_MESSAGE_BYTES,
                 curve: str | os.PathLike | None = None) -> None:
        self.driver = driver
        self.endpoint = protocol.parse_address(bind)
        self._token = protocol.resolve_token(token)
        self.lockstep = lockstep
        self.watchdog_s, self.lease_s = watchdog_s, lease_s
        self.safety = SafetyLimits(driver.action_space, max_relative_target)
        self.stats = ServerStats()
        self._nonces = protocol.NonceCache()
        self._ctx = zmq.Context()
        self._threads: list[threading.Thread] = []
        # At interpreter exit (or when an unserved server is collected): stop the loop and
        # end the context, rather than leave it to a finaliser that can block on sockets.
        self._stop = threading.Event()
        self._finalizer = weakref.finalize(self, _shut_down, self._stop, self._ctx,
                                           self._threads)
        self._sock = self._ctx.socket(zmq.ROUTER)
        self._sock.setsockopt(zmq.MAXMSGSIZE, max_message_bytes)
        self._sock.setsockopt(zmq.LINGER, 0)
        self.encrypted = curve is not None
        if self.encrypted:
            secure_server(self._sock, curve)
        if self.endpoint.endswith(":0"):
            port = self._sock.bind_to_random_port(self.endpoint[:-2])
            self.endpoint = f"{self.endpoint[:-2]}:{port}"
        else:
            self._sock.bind(self.endpoint)
        self.controller: bytes | None = None
        self._last_controller: bytes | None = None
        self._preempted: set[bytes] = set()  # clients whose control was taken over
        self._last_heard = 0.0
        self._last_command = 0.0
        self._previous: np.ndarray | None = None
        self._target: np.ndarray | None = None  # newest command (real-time mode)
        self._moving = False  # commanded since the last hold: the watchdog guards this
        self._pending: list[tuple[bytes, str]] = []  # step replies due after the next tick
        self.estopped = False
        self.episode_over = True

    # -- loop ----------------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Run until :meth:`stop` (or Ctrl-C); the driver is held on the way out."""
        period = 1.0 / self.driver.control_hz
        next_tick = time.perf_counter() + period
        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        log.info("serving %s on %s (%s)", type(self.driver).__name__, self.endpoint,
                 "lockstep" if self.lockstep else f"{self.driver.control_hz:g} Hz")
        try:
            while not self._stop.is_set():
                wait = 0.05 if self.lockstep else max(0.0, next_tick - time.perf_counter())
                if poller.poll(int(wait * 1000)):
                    for _ in range(MAX_MESSAGES_PER_TICK):  # a flood cannot starve the loop
                        if not self._sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                            break
                        self._handle(self._sock.recv_multipart(copy=True))
                self._watchdog()
                if not self.lockstep and time.perf_counter() >= next_tick:
                    self.stats.tick_lateness.append(time.perf_counter() - next_tick)
                    self.stats.ticks += 1
                    try:
                        self._tick()
                    except Exception:  # noqa: BLE001 - a driver fault holds, the loop goes on
                        log.exception("control tick failed; holding the robot")
                        self._pending = []
                        self._safe_hold()
                    next_tick += period
                    if time.perf_counter() > next_tick + period:  # fell behind: skip ahead
                        next_tick = time.perf_counter() + period
        finally:
            self._safe_hold()
            self._ctx.destroy(linger=0)

    def stop(self) -> None:
        self._stop.set()

    def start_thread(self) -> threading.Thread:
        """Serve in a daemon thread (tests, notebooks); returns the thread."""
        thread = threading.Thread(target=self.serve_forever, name="imle-serve", daemon=True)
        self._threads.append(thread)
        thread.start()
        return thread

    def _tick(self) -> None:
        if self._target is not None and not (self.estopped or self.episode_over):
            self.driver.act(self._target)
            self.stats.steps += 1
        if self._pending:
            self._reply_obs(self._pending)
            self._pending = []

    def _reply_obs(self, requests: list[tuple[bytes, str]]) -> None:
        """Observe once and answer each (identity, nonce) with it."""
        obs, info = self.driver.observe()
        info = protocol.json_info(info)
        stamp = info.pop("timestamp", None)  # kept out of info: it differs every run
        self.episode_over = bool(info.get("terminated") or info.get("truncated"))
        arrays = protocol.split_obs(obs)
        for identity, nonce in requests:
            self._reply(identity, nonce, "obs", {"info": info, "timestamp": stamp}, arrays)

    def _watchdog(self) -> None:
        now = time.monotonic()
        if self._moving and now - self._last_command > self.watchdog_s:
            log.warning("watchdog: no command for %.2f s, holding the robot",
                        now - self._last_command)
            self.stats.watchdog_trips += 1
            self._safe_hold()
        if self.controller is not None and now - self._last_heard > self.lease_s:
            log.info("controller %s silent for %.1f s: control released (it may go on "
                     "if nobody else takes control)", _name(self.controller),
                     now - self._last_heard)
            self.controller = None  # the watchdog has already held a moving robot

    def _safe_hold(self) -> None:
        """Stop commanding and tell the driver to hold (never raises)."""
        self._target, self._moving = None, False
        try:
            self.driver.hold()
        except Exception:  # noqa: BLE001 - holding must never take the server down
            log.exception("driver.hold() failed")

    # -- messages --------------------------------------------------------------------
    def _handle(self, frames: list[bytes]) -> None:
        self.stats.messages += 1
        if len(frames) < 2:
            self.stats.refuse("malformed")
            return  # not even an identity and a frame: nothing to answer
        identity, body = frames[0], frames[1:]
        try:
            message = protocol.decode(self._token, body)
            self._nonces.check(message.nonce)
        except protocol.ProtocolError as err:
            self.stats.refuse(err.code)
            log.warning("refused a message (%s): %s", err.code, err)
            self._sock.send_multipart([identity, PLAIN_ERROR, err.code.encode(),
                                       str(err).encode()[:500]])
            return
        try:
            self._dispatch(identity, message)
        except Refusal as err:
            self.stats.refuse(err.code)
            self._reply(identity, message.nonce, "error", {"code": err.code,
                                                           "message": str(err)})
        except Exception as err:  # noqa: BLE001 - a driver fault is reported, the server stays
            log.exception("request %s failed", message.kind)
            self.stats.refuse("internal")
            self._safe_hold()
            self._reply(identity, message.nonce, "error",
                        {"code": "internal", "message": f"{type(err).__name__}: {err}"})

    def _reply(self, identity: bytes, nonce: str, kind: str, fields: dict | None = None,
               arrays: dict | None = None) -> None:
        frames = protocol.encode(self._token, kind, fields, arrays, reply_to=nonce)
        self._sock.send_multipart([identity, *frames])

    def _claim(self, identity: bytes, kind: str) -> None:
        """Make ``identity`` the controller for a ``kind`` request, or refuse it.

        The newest client takes over (``hello``: a new env has connected, say a person's
        teleop or a script started after a crashed one); the robot is held and the
        episode ends at the handover. A preempted client is refused with ``preempted``
        until it resets while nobody else controls the robot.
        """
        if identity == self.controller:
            self._last_heard = time.monotonic()
            return
        if identity in self._preempted and (self.controller is not None
                                            or kind not in ("hello", "reset")):
            raise Refusal("preempted", "another client took control of this robot and your "
                          "episode ended; call reset() to take control back once that client "
                          "has closed, or make a new env to take it over")
        if self.controller is not None:
            if kind != "hello":
                raise Refusal("busy", "another client controls this robot")
            log.warning("client %s takes control over from %s: robot held, episode ended",
                        _name(identity), _name(self.controller))
            self._preempted.add(self.controller)
            for pending, nonce in self._pending:  # an unanswered step of the old controller
                self._reply(pending, nonce, "error", {"code": "preempted", "message":
                            "another client took control of this robot"})
            self._pending = []
            self._release()
        elif identity != self._last_controller:
            self.episode_over = True  # a new controller starts with a reset
        self._preempted.discard(identity)
        self.controller = self._last_controller = identity
        self._last_heard = time.monotonic()
        log.info("client %s controls the robot", _name(identity))

    def _release(self) -> None:
        """No controller: hold the robot; the next controller must reset first."""
        self.controller = None
        self.episode_over = True
        self._safe_hold()

    def _dispatch(self, identity: bytes, msg: protocol.Message) -> None:
        kind, nonce = msg.kind, msg.nonce
        if kind == "status":
            self._reply(identity, nonce, "status", {
                **self.stats.as_dict(), "safety": self.safety.counters(),
                "estopped": self.estopped, "controlled": self.controller is not None,
                "held": not self._moving})
            return
        if kind == "estop":  # any authenticated client may stop the robot
            self.estopped = True
            self.episode_over = True  # after clearing, only a reset moves the robot again
            self.stats.estops += 1
            self._safe_hold()
            log.warning("emergency stop by client %s: latched until a controlling client "
                        "clears it", _name(identity))
            self._reply(identity, nonce, "ok", {"estopped": True})
            return
        if kind == "bye":  # leaving never moves anything, and a non-controller's bye is moot
            self._preempted.discard(identity)
            if identity == self.controller:
                log.info("client %s released control", _name(identity))
                self._release()
            self._reply(identity, nonce, "ok", {})
            return
        self._claim(identity, kind)
        if kind == "hello":
            driver = self.driver
            self._reply(identity, nonce, "welcome", {
                "observation_space": space_to_dict(driver.observation_space),
                "action_space": space_to_dict(driver.action_space),
                "control_hz": driver.control_hz, "lockstep": self.lockstep,
                "max_episode_steps": driver.max_episode_steps,
                "driver": type(driver).__name__, "obs_key": driver.obs_key,
                "env_id": driver.env_id, "env_kwargs": driver.env_kwargs or {},
                "action_names": getattr(driver, "action_names", None)})
        elif kind == "clear_estop":
            if self.estopped:
                log.warning("emergency stop cleared by client %s", _name(identity))
            self.estopped = False
            self._reply(identity, nonce, "ok", {"estopped": False})
        elif kind == "reset":
            if self.estopped:
                raise Refusal("estop", "emergency stop is latched: a reset would move the "
                              "robot; clear it first (env.unwrapped.clear_emergency_stop())")
            self._target, self._pending = None, []
            self.driver.home(msg.fields.get("seed"))
            self._previous = self.driver.hold_action()
            self.episode_over = False
            self._last_command = time.monotonic()
            self._reply_obs([(identity, nonce)])
        elif kind == "step":
            self._step(identity, msg)
        elif kind == "render":
            frame = self.driver.render()
            self._reply(identity, nonce, "frame", {},
                        {"frame": frame} if frame is not None else {})
        else:
            raise Refusal("unknown", f"unknown request {kind!r}")

    def _step(self, identity: bytes, msg: protocol.Message) -> None:
        if self.estopped:
            raise Refusal("estop", "emergency stop is latched: clear it "
                          "(env.unwrapped.clear_emergency_stop()), then reset")
        if self.episode_over:
            raise Refusal("episode_over", "the episode has ended (or never began): call reset")
        if "action" not in msg.arrays:
            raise Refusal("bad_action", "step without an action array")
        try:
            action = self.safety.apply(msg.arrays["action"], self._previous)
        except UnsafeAction as err:
            raise Refusal("bad_action", str(err)) from err
        self._previous = action
        self._last_command = time.monotonic()
        self._moving = True
        if self.lockstep:
            self.driver.act(action)
            self.stats.steps += 1
            self._reply_obs([(identity, msg.nonce)])
        else:
            self._target = action
            self._pending.append((identity, msg.nonce))


def _name(identity: bytes | None) -> str:
    """A short, loggable name of a client connection (never the token)."""
    return "none" if identity is None else identity.hex()[:10]


def _shut_down(stop: threading.Event, ctx: zmq.Context, threads: list[threading.Thread]) -> None:
    """Stop serving threads (each ends its context on the way out), else end the context."""
    stop.set()
    others = [t for t in threads if t is not threading.current_thread()]
    for thread in others:
        thread.join(timeout=2.0)
    if not ctx.closed and not any(t.is_alive() for t in others):
        ctx.destroy(linger=0)
