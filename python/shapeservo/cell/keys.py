"""ZeroMQ CURVE keys for the robot link: made once by ``shapeservo cell-keys DIR``, loaded by both sides.

The folder holds one key pair for the robot server and one for the client (the loop), as
ZeroMQ certificate files (``zmq.auth.create_certificates``; Z85 text, the secret halves
readable by the owner only)::

    DIR/server.key          server public key   -> give to every client (``server_public``)
    DIR/server.key_secret   server secret key   -> stays on the robot side (``server_secret``)
    DIR/client.key          client public key   -> copied into ``authorized_clients/``
    DIR/client.key_secret   client secret key   -> stays with the loop (``client_secret``)
    DIR/authorized_clients/ public keys the server accepts (the ZAP authenticator reads this folder)

CURVE encrypts every message and authenticates both ends: a client whose public key is not in
``authorized_clients`` never completes the handshake, so none of its messages reaches the server.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth

from shapeservo._io import atomic_dir
from shapeservo.errors import InputError

__all__ = ["ClientKeys", "ServerKeys", "make_keys"]


#: what a key folder holds; ``overwrite`` replaces only a folder of these
_KEY_FILES = ("server.key", "server.key_secret", "client.key", "client.key_secret", "authorized_clients")


def make_keys(folder: str | Path, *, overwrite: bool = False) -> Path:
    """Writes a fresh server and client key pair into ``folder`` (atomically; refused if it exists unless asked)."""
    if not zmq.has("curve"):
        raise InputError("this libzmq has no CURVE support; install pyzmq's wheel, which bundles libsodium")
    with atomic_dir(folder, overwrite=overwrite, outputs=_KEY_FILES) as tmp:
        for name in ("server", "client"):
            _, secret = zmq.auth.create_certificates(str(tmp), name)
            os.chmod(secret, 0o600)
        (tmp / "authorized_clients").mkdir()
        shutil.copy(tmp / "client.key", tmp / "authorized_clients" / "client.key")
    return Path(folder)


def _load(path: str | Path, *, key: str) -> tuple[bytes, bytes | None]:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{key} = {str(p)!r}: no such key file (make keys with `shapeservo cell-keys DIR`)")
    try:
        public, private = zmq.auth.load_certificate(p)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{key} = {str(p)!r}: not a ZeroMQ certificate ({exc})") from None
    if len(public) != 40 or (private is not None and len(private) != 40):
        raise InputError(f"{key} = {str(p)!r}: keys must be 40 Z85 characters")
    return public, private


def _keys_folder(folder: str | Path, key: str) -> Path:
    """``folder`` as a Path, refused when it is not a folder (its files would be named instead)."""
    f = Path(folder)
    if not f.is_dir():
        raise InputError(f"{key} = {str(f)!r}: no such folder (make keys with `shapeservo cell-keys DIR`)")
    return f


def _load_pair(path: str | Path, *, key: str) -> tuple[bytes, bytes]:
    public, private = _load(path, key=key)
    if private is None:
        raise InputError(f"{key} = {str(path)!r}: a public key file; give the secret one (*.key_secret)")
    mode = Path(path).stat().st_mode & 0o777
    if mode & 0o077 and os.name == "posix":  # as ssh refuses an unprotected private key: others could pose as it
        raise InputError(f"{key} = {str(path)!r}: the secret key is open to others (mode {mode:o}); chmod 600 {path}")
    return public, private


@dataclass(frozen=True)
class ServerKeys:
    """The server's key pair and the folder of client public keys it accepts."""

    public: bytes
    secret: bytes
    authorized_clients: Path

    @classmethod
    def load(cls, server_secret: str | Path, authorized_clients: str | Path) -> ServerKeys:
        folder = Path(authorized_clients)
        if not folder.is_dir() or not any(folder.glob("*.key")):
            raise InputError(f"authorized_clients = {str(folder)!r}: a folder holding client *.key files is needed")
        return cls(*_load_pair(server_secret, key="server_secret"), folder)

    @classmethod
    def from_folder(cls, folder: str | Path, *, key: str = "keys") -> ServerKeys:
        """The keys of a ``shapeservo cell-keys`` folder (``key`` names it in errors)."""
        f = _keys_folder(folder, key)
        return cls.load(f / "server.key_secret", f / "authorized_clients")


@dataclass(frozen=True)
class ClientKeys:
    """The client's key pair and the server's public key it expects."""

    public: bytes
    secret: bytes
    server_public: bytes

    @classmethod
    def load(cls, client_secret: str | Path, server_public: str | Path) -> ClientKeys:
        return cls(*_load_pair(client_secret, key="client_secret"), _load(server_public, key="server_public")[0])

    @classmethod
    def from_folder(cls, folder: str | Path, *, key: str = "keys") -> ClientKeys:
        """The keys of a ``shapeservo cell-keys`` folder (``key`` names it in errors)."""
        f = _keys_folder(folder, key)
        return cls.load(f / "client.key_secret", f / "server.key")

    @classmethod
    def generate(cls, server_public: bytes) -> ClientKeys:
        """A fresh random client key pair (not authorised anywhere): what an intruder would have."""
        public, secret = zmq.curve_keypair()
        return cls(public, secret, server_public)
