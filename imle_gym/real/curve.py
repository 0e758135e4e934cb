"""Encryption of the robot link with ZeroMQ's CURVE (CurveZMQ), on top of the HMAC token.

The token authenticates every message but sends it in the clear, camera frames
included; anyone on the network path can watch the robot. With CURVE the server holds a
key pair (``imle curve-keys DIR`` writes ``DIR/server.key`` and ``DIR/server.key_secret``
in ZeroMQ's certificate format, through ``zmq.auth``) and every client is given the
public half: the link is then encrypted and the client knows it talks to that server.
Clients draw a fresh key pair of their own per connection; who may control the robot is
still decided by the token.

    imle curve-keys keys/                                    # once, on the robot machine
    imle serve --driver ... --token T --curve keys/          # keys/server.key_secret
    RealRobotEnv("robot:5555", token=T, server_key="keys/server.key")   # copy of the public
"""

from __future__ import annotations

import os
from pathlib import Path

from imle_gym.errors import InvalidInput, refuse_to_overwrite

NAME = "server"


def make_keys(folder: str | os.PathLike, overwrite: bool = False) -> tuple[Path, Path]:
    """Write a server key pair to ``folder``; returns (public, secret) paths. The secret
    file is readable by its owner only."""
    import zmq.auth

    folder = Path(folder)
    public, secret = folder / f"{NAME}.key", folder / f"{NAME}.key_secret"
    for path in (public, secret):
        refuse_to_overwrite(path, overwrite)
    folder.mkdir(parents=True, exist_ok=True)
    made_public, made_secret = zmq.auth.create_certificates(folder, NAME)
    os.chmod(made_secret, 0o600)
    return Path(made_public), Path(made_secret)


def _load(path: str | os.PathLike) -> tuple[bytes, bytes | None]:
    import zmq.auth

    path = Path(path)
    if path.is_dir():
        path = path / f"{NAME}.key_secret"
    if not path.exists():
        raise InvalidInput(f"no CURVE key at {path}: make a pair with `imle curve-keys DIR`")
    try:
        return zmq.auth.load_certificate(path)
    except ValueError as err:
        raise InvalidInput(f"{path} is not a ZeroMQ CURVE certificate: {err}") from err


def server_keys(path: str | os.PathLike) -> tuple[bytes, bytes]:
    """(public, secret) from a ``.key_secret`` file or the folder holding one."""
    public, secret = _load(path)
    if secret is None:
        raise InvalidInput(f"{path} holds only a public key: the server needs the "
                           f"{NAME}.key_secret file")
    return public, secret


def server_public_key(path: str | os.PathLike) -> bytes:
    """The server's public key from its ``.key`` (or ``.key_secret``) file."""
    return _load(path)[0]


def secure_server(sock, path: str | os.PathLike) -> None:
    """Make a ROUTER socket a CURVE server with the key pair at ``path`` (before bind)."""
    public, secret = server_keys(path)
    sock.curve_secretkey, sock.curve_publickey = secret, public
    sock.curve_server = True


def secure_client(sock, server_key: str | os.PathLike | bytes) -> None:
    """Make a DEALER socket a CURVE client of the server whose public key is given (a
    file, or the key itself), with a fresh key pair of its own (before connect)."""
    import zmq

    key = server_key if isinstance(server_key, bytes) else server_public_key(server_key)
    sock.curve_publickey, sock.curve_secretkey = zmq.curve_keypair()
    sock.curve_serverkey = key
