"""The policy machine's end of the robot link: requests with timeouts, never a hang."""

from __future__ import annotations

import os
import secrets
import time
import weakref

import zmq

from imle_gym.real import protocol
from imle_gym.real.curve import secure_client
from imle_gym.real.server import PLAIN_ERROR


class RobotConnectionError(ConnectionError):
    """The robot server did not answer in time (not running, unreachable, or stalled)."""


class RobotRefused(RuntimeError):
    """The server answered with a refusal; ``code`` says which (busy, estop, auth, ...)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"robot server refused ({code}): {message}")
        self.code = code


class RobotClient:
    """Authenticated request/reply to an ``imle serve`` server.

    Every request waits at most ``timeout_s``; on a timeout the socket is rebuilt, so a
    late reply to an abandoned request can never be taken for the answer to a new one
    (replies also carry the nonce of their request, which is checked).
    """

    def __init__(self, address: str, token: str | None = None, timeout_s: float = 5.0,
                 server_key: str | os.PathLike | bytes | None = None) -> None:
        self.endpoint = protocol.parse_address(address)
        self.server_key = server_key  # CURVE: the server's public key (imle_gym.real.curve)
        self._token = protocol.resolve_token(token)
        self.timeout_s = float(timeout_s)
        self._ctx = zmq.Context()
        # Destroyed when the client is collected or at interpreter exit, whichever is first:
        # a context left to pyzmq's own finaliser at exit can block in zmq_ctx_term on a
        # socket that outlives it, and the user's process then never exits.
        self._finalizer = weakref.finalize(self, destroy_context, self._ctx)
        self._sock: zmq.Socket | None = None
        #: Replies that answered none of this client's current requests (late answers to
        #: abandoned ones, or, were the server to misroute, someone else's): skipped.
        self.stale_replies = 0
        self._connect()

    def _connect(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
        self._sock = self._ctx.socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        if self.server_key is not None:
            secure_client(self._sock, self.server_key)
        self._sock.connect(self.endpoint)

    def request(self, kind: str, fields: dict | None = None,
                arrays: dict | None = None) -> protocol.Message:
        nonce = secrets.token_hex(16)
        frames = protocol.encode(self._token, kind, fields, arrays, nonce=nonce)
        self._sock.send_multipart(frames)
        deadline = time.monotonic() + self.timeout_s  # stale replies do not extend it
        while True:
            left_ms = max(0, int((deadline - time.monotonic()) * 1000))
            if not self._sock.poll(left_ms):
                self._connect()
                raise RobotConnectionError(
                    f"no reply from the robot server at {self.endpoint} within "
                    f"{self.timeout_s:g} s: is `imle serve` running there, and is the "
                    "address right? (A server started with --curve answers only clients "
                    "given its public key: server_key=..., --server-key.)")
            reply = self._sock.recv_multipart()
            if reply and reply[0] == PLAIN_ERROR:  # unauthenticated: only ever an error
                code = reply[1].decode(errors="replace") if len(reply) == 3 else "malformed"
                raise RobotRefused(code, reply[-1].decode(errors="replace"))
            message = protocol.decode(self._token, reply)
            if message.reply_to != nonce:
                self.stale_replies += 1
                continue  # a late answer to an earlier request: not ours
            if message.kind == "error":
                raise RobotRefused(message.fields.get("code", "error"),
                                   message.fields.get("message", ""))
            return message

    def close(self) -> None:
        self._sock = None
        self._finalizer()


def destroy_context(ctx: zmq.Context) -> None:
    """Close every socket of ``ctx`` without waiting on unsent messages, then end it."""
    if not ctx.closed:
        ctx.destroy(linger=0)
