"""The client end of the robot link: a :class:`~shapeservo.cell.robot.RobotBackend` across ZeroMQ.

Why ZeroMQ and not gRPC: the messages are four small fixed JSON objects (see
:mod:`~shapeservo.cell.messages`), robot-side programs are often small scripts next to a vendor
SDK (Python, C++, Java on KUKA Sunrise) where a libzmq binding is one package and no code
generation, and CURVE gives authenticated encryption with two key files and no certificate
authority. The client is a DEALER socket (so a server that stops answering never wedges it, as
a REQ socket would): each request carries the next sequence number; the reply whose ``ack``
equals it is awaited until ``deadline_s``; replies to earlier requests (late, duplicated) are
ignored and counted.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Mapping

import numpy as np
import zmq

from shapeservo._validate import FloatArray, float_array, instance, real
from shapeservo.cell.keys import ClientKeys
from shapeservo.cell.messages import (
    MAX_MESSAGE_BYTES,
    Heartbeat,
    Hello,
    State,
    Stop,
    Target,
    decode_state,
    encode,
)
from shapeservo.errors import InputError, RobotLinkError, SafetyStopError

__all__ = ["LinkRobot"]

log = logging.getLogger("shapeservo.cell.link")

#: The longest reply deadline, s (a poll in whole ms must hold it; 1e9 overflowed it).
MAX_DEADLINE_S = 3600.0


def check_endpoint(address: object, what: str, *, bind: bool) -> str:
    """``address`` when it is ``tcp://HOST:PORT`` with a port in 1-65535 (0 too, "any", where ``bind``) and a
    numeric host, where it is one, a valid IP address; an :class:`InputError` naming ``what`` otherwise
    (ZeroMQ takes port 99999 as 34463, mod 65536, and reports 256.1.1.1 as a link with no reply)."""
    import ipaddress
    import re

    m = re.fullmatch(r"tcp://(\[[^\]]+\]|[^:\[\]]+):(\d+)", address) if isinstance(address, str) else None
    if m is None or not isinstance(address, str):
        raise InputError(f"{what} = {address!r} must be tcp://HOST:PORT")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    if host == "*" and not bind:  # ZeroMQ's connect raised "Invalid argument" (a traceback from `servo`)
        raise InputError(f"{what} = {address!r}: '*' (every interface) is for binding; give the server's host")
    if not (0 if bind else 1) <= port <= 65535:
        raise InputError(f"{what} = {address!r}: port {port} is out of range: {0 if bind else 1}-65535")
    if host != "*" and (re.fullmatch(r"[\d.]+", host) or ":" in host):
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise InputError(f"{what} = {address!r}: {host} is not an IP address") from None
    return address


class LinkRobot:
    """A robot server's arms, across the link.

    Args:
        address: the server's ``tcp://HOST:PORT``.
        keys: the client's CURVE keys and the server's public key (None: a plain link, for tests).
        deadline_s: how long one request waits for its reply.

    Raises:
        RobotLinkError: no reply to ``hello`` within the deadline (server down, unreachable, wrong keys).
    """

    def __init__(self, address: str, *, keys: ClientKeys | None, deadline_s: float = 0.05) -> None:
        check_endpoint(address, "address", bind=False)
        deadline_s = real("deadline_s", deadline_s, 0.0, MAX_DEADLINE_S, lo_open=True)
        if keys is not None:
            instance("keys", keys, ClientKeys)
        self.address = address
        self.deadline_s = float(deadline_s)
        self.stale_replies = 0
        self.round_trip_s: deque[float] = deque(maxlen=1000)  # the last 1000 round trips, s
        self._seq = 0
        self._ctx = zmq.Context()
        self._sock = self._ctx.socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.MAXMSGSIZE, 64 * MAX_MESSAGE_BYTES)
        if keys is not None:
            self._sock.curve_secretkey = keys.secret
            self._sock.curve_publickey = keys.public
            self._sock.curve_serverkey = keys.server_public
        self._sock.connect(address)
        try:
            self._state = self._request(Hello, deadline_s=max(self.deadline_s, 1.0))
            if not self._state.accepted:
                raise RobotLinkError(f"{address}: the robot server refused the session: {self._state.error}")
        except RobotLinkError:
            self.close()
            raise
        self._names = {k: tuple(v) for k, v in self._state.joint_names.items()}
        self._arms = tuple(self._state.q)
        if set(self._names) != set(self._arms) or any(len(self._names[k]) != len(self._state.q[k]) for k in self._arms):
            self.close()
            raise RobotLinkError(
                f"{address}: the robot server's hello names the joints of arms {sorted(self._names)} and reports "
                f"the joints of {sorted(self._arms)}: they do not match"
            )

    def close(self) -> None:
        self._sock.close(linger=0)
        self._ctx.term()

    def __enter__(self) -> LinkRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(
        self, kind: type[Hello | Heartbeat | Target | Stop], *, deadline_s: float | None = None, **fields: object
    ) -> State:
        self._seq += 1
        seq = self._seq
        msg = kind(seq=seq, **fields)  # type: ignore[arg-type]
        t0 = time.monotonic()
        end = t0 + (self.deadline_s if deadline_s is None else deadline_s)
        try:
            self._sock.send(encode(msg), zmq.NOBLOCK)
        except zmq.Again:
            raise RobotLinkError(f"{self.address}: cannot send {msg.type} #{seq}: the link is not connected") from None
        except zmq.ZMQError as exc:  # closed
            raise RobotLinkError(f"{self.address}: cannot send {msg.type} #{seq}: {exc}") from None
        while True:
            left_ms = (end - time.monotonic()) * 1e3
            if left_ms <= 0 or not self._sock.poll(max(1, int(left_ms))):
                raise RobotLinkError(
                    f"{self.address}: no reply to {msg.type} #{seq} within {(end - t0) * 1e3:.0f} ms "
                    "(server stopped, unreachable, or the keys do not match)"
                )
            frames = self._sock.recv_multipart()
            if len(frames) != 1:
                raise RobotLinkError(f"{self.address}: malformed reply refused ({len(frames)} frames, expected 1)")
            state = decode_state(frames[0])
            if state.ack == seq:
                self.round_trip_s.append(time.monotonic() - t0)
                self._state = state
                return state
            self.stale_replies += 1
            log.debug("ignored a reply to #%d while waiting for #%d", state.ack, seq)

    # ------------------------------------------------------------------ RobotBackend

    @property
    def arm_names(self) -> tuple[str, ...]:
        return self._arms

    def joint_names(self) -> dict[str, tuple[str, ...]]:
        return dict(self._names)

    def read(self) -> dict[str, FloatArray]:
        state = self._request(Heartbeat)
        if not state.accepted:  # e.g. "no session": another client took the server over
            raise RobotLinkError(f"{self.address}: heartbeat refused by the robot server: {state.error}")
        return self._joints(state)

    def _joints(self, state: State) -> dict[str, FloatArray]:
        if tuple(state.q) != self._arms or any(len(v) != len(self._names[k]) for k, v in state.q.items()):
            raise RobotLinkError(f"{self.address}: the reply's arms or joints changed: {sorted(state.q)}")
        return {k: np.array(v, dtype=np.float64) for k, v in state.q.items()}

    def command(self, q: Mapping[str, FloatArray]) -> None:
        """Sends joint targets (rad or m) of some or all arms; refuses unknown arms, wrong joint counts and
        non-finite values here, before anything is sent (the server then checks its own limits)."""
        state = self._request(Target, q=self._targets(q))
        if not state.accepted:
            raise SafetyStopError(f"{self.address}: target refused by the robot server: {state.error}")

    def _targets(self, q: Mapping[str, FloatArray]) -> dict[str, list[float]]:
        if not isinstance(q, Mapping) or not q:
            raise InputError(f"targets must map arm names to joint arrays, got {type(q).__name__}")
        values = {}
        for arm, v in q.items():
            if arm not in self._names:
                raise InputError(f"targets: {arm!r} is not an arm of the robot server ({', '.join(self._arms)})")
            values[arm] = float_array(f"targets[{arm!r}]", v, (len(self._names[arm]),)).tolist()
        return values

    def stop(self, reason: str) -> None:
        """Asks the server to stop every arm; never raises: a stop not confirmed, or refused by the server
        (its backend failed to stop), is logged as a warning."""
        try:
            state = self._request(Stop, reason=str(reason)[:200])
        except RobotLinkError as exc:
            log.warning("stop not confirmed: %s", exc)
            return
        if not state.accepted:
            log.warning("stop refused by the robot server: %s", state.error)

    def resume(self) -> None:
        state = self._request(Hello)
        if not state.accepted:
            raise SafetyStopError(f"{self.address}: the robot server refused a new session: {state.error}")

    @property
    def stopped(self) -> bool:
        return self._state.stopped

    def faults(self) -> tuple[str, ...]:
        return tuple(self._state.faults)
