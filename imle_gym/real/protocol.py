"""The robot link's wire format: authenticated ZeroMQ multipart messages, no pickle.

A message is a list of frames::

    [header JSON, array buffer 0, array buffer 1, ..., HMAC-SHA256 tag]

The header holds the protocol version, the message kind, a fresh random nonce, the
sender's clock, JSON fields and, for each numpy array, its name, dtype (from a short
allow-list) and shape; the buffers carry the raw bytes. The tag is an HMAC over every
preceding frame with the shared token, so a message cannot be forged or altered without
the token, and the receiver refuses a nonce it has already seen (or a clock too far from
its own), so a captured message cannot be replayed. Replies name the nonce of the request
they answer, so a stale reply cannot be mistaken for a fresh one.

Why ZeroMQ (pyzmq): one small wheel with no code generation, message framing, reconnects
and a transport-level size cap (``MAXMSGSIZE``) for free, and zero-copy frames for camera
images; gRPC would add protobuf schemas and a heavier runtime for the same two calls.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from imle_gym.errors import InvalidConfig, InvalidInput

PROTOCOL_VERSION = 1
TOKEN_ENV = "IMLE_ROBOT_TOKEN"
DEFAULT_PORT = 5555
MAX_MESSAGE_BYTES = 32 * 2**20  # larger messages are dropped by ZeroMQ itself
MAX_HEADER_BYTES = 64 * 2**10
MAX_CLOCK_SKEW_S = 60.0
ALLOWED_DTYPES = ("uint8", "int8", "uint16", "int16", "int32", "int64", "float16", "float32",
                  "float64", "bool")
_TAG_BYTES = 32


class ProtocolError(ValueError):
    """A message that is malformed, unauthenticated, replayed or of another version.

    ``code`` names which (one of :data:`PROTOCOL_CODES`); the server sends it back as is.
    """

    def __init__(self, message: str, code: str = "malformed") -> None:
        super().__init__(message)
        if code not in PROTOCOL_CODES:
            raise InvalidInput(f"unknown protocol error code {code!r}")
        self.code = code


#: Why a message was refused before it reached the server's logic.
PROTOCOL_CODES = ("auth", "version", "replay", "clock", "malformed")


def resolve_token(token: str | None) -> bytes:
    """The shared secret from the argument or ``$IMLE_ROBOT_TOKEN``; refuse to run without."""
    token = token if token else os.environ.get(TOKEN_ENV)
    if not token:
        raise InvalidInput(
            f"no robot token: pass token=... (--token) or set ${TOKEN_ENV}, the same on the "
            "robot server and the policy machine; make one with "
            "python -c 'import secrets; print(secrets.token_hex(16))'")
    if len(token) < 8:
        raise InvalidInput("the robot token is too short: use at least 8 characters")
    return token.encode()


def parse_address(address: str, default_host: str = "127.0.0.1") -> str:
    """``host:port``, ``:port`` or ``tcp://host:port`` -> a ZeroMQ endpoint."""
    if "://" in address:
        return address
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        raise InvalidInput(f"robot address {address!r} must look like host:port, e.g. "
                           f"127.0.0.1:{DEFAULT_PORT}")
    return f"tcp://{host or default_host}:{port}"


@dataclass
class Message:
    """A decoded message: its kind, JSON fields and named numpy arrays."""

    kind: str
    fields: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    nonce: str = ""
    reply_to: str | None = None


def _tag(token: bytes, frames: list[bytes]) -> bytes:
    mac = hmac.new(token, digestmod=hashlib.sha256)
    for frame in frames:
        mac.update(len(frame).to_bytes(8, "little"))  # frame boundaries are authenticated too
        mac.update(frame)
    return mac.digest()


def encode(token: bytes, kind: str, fields: dict[str, Any] | None = None,
           arrays: dict[str, np.ndarray] | None = None, reply_to: str | None = None,
           nonce: str | None = None) -> list[bytes]:
    """A message as authenticated frames."""
    specs, buffers = [], []
    for name, value in (arrays or {}).items():
        value = np.ascontiguousarray(value)
        if value.dtype.name not in ALLOWED_DTYPES:
            raise InvalidConfig(f"array {name!r} has dtype {value.dtype}; the robot link carries "
                                f"{ALLOWED_DTYPES}")
        specs.append({"name": name, "dtype": value.dtype.name, "shape": list(value.shape)})
        buffers.append(value.tobytes())
    header = {"v": PROTOCOL_VERSION, "kind": kind, "nonce": nonce or secrets.token_hex(16),
              "time": time.time(), "reply_to": reply_to, "fields": fields or {},
              "arrays": specs}
    frames = [json.dumps(header, allow_nan=False).encode(), *buffers]
    return [*frames, _tag(token, frames)]


def decode(token: bytes, frames: list[bytes], check_time: bool = True) -> Message:
    """Verify and decode frames; raise :class:`ProtocolError` saying what is wrong."""
    if len(frames) < 2:
        raise ProtocolError(f"a message has a header and a tag; got {len(frames)} frame(s)")
    *body, tag = frames
    if len(tag) != _TAG_BYTES or not hmac.compare_digest(tag, _tag(token, body)):
        raise ProtocolError("authentication failed: the robot token differs between client "
                            "and server, or the message was altered", "auth")
    if len(body[0]) > MAX_HEADER_BYTES:
        raise ProtocolError(f"header of {len(body[0])} bytes is over {MAX_HEADER_BYTES}")
    try:
        header = json.loads(body[0])
        version, kind, nonce = header["v"], str(header["kind"]), str(header["nonce"])
        specs, fields = header["arrays"], dict(header["fields"])
        sent = float(header["time"])
    except (ValueError, KeyError, TypeError) as err:
        raise ProtocolError(f"malformed header: {err}") from err
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {version} is not this side's "
                            f"{PROTOCOL_VERSION}: install the same imle-policy on both", "version")
    if check_time and abs(time.time() - sent) > MAX_CLOCK_SKEW_S:
        raise ProtocolError(f"message clock is {time.time() - sent:+.0f} s off; sync the "
                            "clocks (NTP) of robot and policy machine", "clock")
    if len(specs) != len(body) - 1:
        raise ProtocolError(f"header lists {len(specs)} arrays but {len(body) - 1} came")
    arrays = {}
    for spec, buffer in zip(specs, body[1:]):
        try:
            name, dtype = str(spec["name"]), str(spec["dtype"])
            shape = tuple(int(d) for d in spec["shape"])
        except (KeyError, TypeError, ValueError) as err:
            raise ProtocolError(f"malformed array spec {spec!r}") from err
        if dtype not in ALLOWED_DTYPES or any(d < 0 for d in shape):
            raise ProtocolError(f"array {name!r}: dtype {dtype!r} / shape {shape} not allowed")
        expected = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        if expected != len(buffer):
            raise ProtocolError(f"array {name!r}: {len(buffer)} bytes for shape {shape} "
                                f"{dtype} ({expected} expected)")
        arrays[name] = np.frombuffer(buffer, dtype=dtype).reshape(shape).copy()
    return Message(kind, fields, arrays, nonce, header.get("reply_to"))


class NonceCache:
    """Nonces seen within the clock window; a repeat is a replay.

    Entries age by the monotonic clock, so a step of the wall clock cannot empty the cache
    early; a message older than the window is refused by its timestamp anyway.
    """

    def __init__(self, size: int = 100_000) -> None:
        self.size = size
        self._seen: OrderedDict[str, float] = OrderedDict()

    def check(self, nonce: str) -> None:
        if not nonce or len(nonce) > 64:
            raise ProtocolError("message nonce is missing or too long")
        if nonce in self._seen:
            raise ProtocolError("replayed message: this nonce was already used", "replay")
        now = time.monotonic()
        self._seen[nonce] = now
        horizon = now - 2 * MAX_CLOCK_SKEW_S
        while self._seen and (len(self._seen) > self.size
                              or next(iter(self._seen.values())) < horizon):
            self._seen.popitem(last=False)


def json_info(info: dict[str, Any]) -> dict[str, Any]:
    """The JSON-safe scalars of an info dict (numpy scalars converted; the rest dropped)."""
    out = {}
    for key, value in info.items():
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, bool | int | str) or (isinstance(value, float)
                                                  and np.isfinite(value)):
            out[str(key)] = value
    return out


def split_obs(obs) -> dict[str, np.ndarray]:
    """An observation (array or dict of arrays) -> named arrays for the wire."""
    if isinstance(obs, dict):
        return {f"obs.{k}": np.asarray(v) for k, v in obs.items()}
    return {"obs": np.asarray(obs)}


def join_obs(arrays: dict[str, np.ndarray]):
    """The inverse of :func:`split_obs`."""
    if "obs" in arrays:
        return arrays["obs"]
    return {k[4:]: v for k, v in arrays.items() if k.startswith("obs.")}
