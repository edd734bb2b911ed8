"""The reference robot server: any :class:`~shapeservo.cell.robot.RobotBackend` behind the ZeroMQ link.

A ROUTER socket (CURVE-encrypted, clients authenticated against ``authorized_clients`` by a ZAP
authenticator) bound to ``tcp://127.0.0.1`` unless told otherwise. One client session at a time:
``hello`` opens it (and clears a stop); every request is answered by one ``state`` message; a
request whose ``seq`` is not above the session's last one is a duplicate or out of order and is
ignored (counted, unanswered); malformed or oversized requests are dropped (counted).

A watchdog thread, separate from the socket thread, stops the arms when the session has been
silent for ``heartbeat_timeout_s``; it goes on watching when the socket thread dies (:meth:`kill`),
as a robot controller's own watchdog outlives a crashed link process.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zmq
import zmq.auth.thread

from shapeservo.cell.keys import ServerKeys
from shapeservo.cell.link import check_endpoint
from shapeservo.cell.messages import (
    MAX_MESSAGE_BYTES,
    Hello,
    State,
    Stop,
    Target,
    decode_request,
    encode,
)
from shapeservo.cell.robot import RobotBackend
from shapeservo.errors import InputError, RobotLinkError

__all__ = ["RobotServer", "ServerStats"]

log = logging.getLogger("shapeservo.cell.server")
_POLL_MS = 5
#: Malformed requests logged one by one before the log keeps one in a thousand.
_MALFORMED_LOGGED = 10


@dataclass
class ServerStats:
    """What the server saw: the last accepted targets (``keep_targets`` of them), counts by kind."""

    accepted: deque[Target]
    accepted_total: int = 0
    refused: int = 0
    stale: int = 0
    malformed: int = 0
    requests: int = 0
    watchdog_stops: int = 0


class RobotServer:
    """Serves ``robot`` on ``bind`` (port 0: a free port, see :attr:`address`).

    Args:
        robot: the arms (a simulated robot, or an adapter to a real controller).
        keys: CURVE keys; None only with ``insecure=True`` (a plain, unauthenticated link, for tests).
        bind: ``tcp://HOST:PORT``; binding to anything but 127.0.0.1 / ::1 needs ``keys``.
        heartbeat_timeout_s: silence after which the watchdog stops the arms.
        insecure: allow ``keys = None`` (plain, unauthenticated; loopback only; for tests).
        keep_targets: how many of the last accepted targets :attr:`stats` keeps (a bounded log).

    Fault injection (tests): ``reply_delay_s`` is slept before every reply, ``mute`` drops every request,
    ``corrupt`` answers with bytes off the schema, :meth:`kill` ends the socket thread without a word.
    """

    def __init__(
        self,
        robot: RobotBackend,
        *,
        keys: ServerKeys | None,
        bind: str = "tcp://127.0.0.1:0",
        heartbeat_timeout_s: float = 0.25,
        insecure: bool = False,
        keep_targets: int = 1000,
    ) -> None:
        check_endpoint(bind, "bind", bind=True)
        if keys is None and not insecure:
            raise InputError("a robot server needs CURVE keys (make them with `shapeservo cell-keys DIR`)")
        if keys is None and not bind.startswith(("tcp://127.0.0.1:", "tcp://[::1]:")):
            raise InputError(f"bind = {bind!r}: an insecure robot server binds to 127.0.0.1 only")
        if not heartbeat_timeout_s > 0:
            raise InputError(f"heartbeat_timeout_s = {heartbeat_timeout_s} must be > 0")
        self.robot = robot
        self.stats = ServerStats(deque(maxlen=keep_targets))
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.reply_delay_s = 0.0
        self.mute = False  # fault injection: read and drop every request
        self.corrupt = False  # fault injection: answer with bytes off the schema
        self._ctx = zmq.Context()
        self._auth: zmq.auth.thread.ThreadAuthenticator | None = None
        self._sock = self._socket(keys, bind)
        self.address: str = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self._session: bytes | None = None
        self._last_seq = -1
        self._last_heard = time.monotonic()
        self._serving = threading.Event()
        self._watching = threading.Event()
        self._threads: list[threading.Thread] = []

    def _socket(self, keys: ServerKeys | None, bind: str) -> zmq.Socket[bytes]:
        sock = self._ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, 64 * MAX_MESSAGE_BYTES)
        if keys is not None:
            self._auth = zmq.auth.thread.ThreadAuthenticator(self._ctx)
            self._auth.start()
            self._auth.configure_curve(domain="*", location=str(keys.authorized_clients))
            sock.curve_secretkey = keys.secret
            sock.curve_publickey = keys.public
            sock.curve_server = True
        try:
            sock.bind(bind)
        except zmq.ZMQError as exc:
            self._close(sock)
            raise InputError(f"bind = {bind!r}: cannot bind ({exc})") from None
        return sock

    # ------------------------------------------------------------------ life cycle

    def start(self) -> RobotServer:
        """Starts the socket and watchdog threads; returns self."""
        self._serving.set()
        self._watching.set()
        self._last_heard = time.monotonic()
        for target, name in ((self._serve, "link"), (self._watch, "watchdog")):
            t = threading.Thread(target=target, name=f"robot-server-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stops the arms ("server shut down"), the threads and the socket (also when the backend's stop
        raises: that is logged, and the threads and socket still close)."""
        self._call(lambda: self.robot.stop("robot server shut down"))
        self._serving.clear()
        self._watching.clear()
        for t in self._threads:
            t.join(timeout=2.0)
        self._close(self._sock)

    def kill(self) -> None:
        """Fault injection: the socket thread dies without a word; only the watchdog remains."""
        self._serving.clear()
        self._threads[0].join(timeout=2.0)
        self._sock.close(linger=0)

    def __enter__(self) -> RobotServer:
        return self.start() if not self._threads else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close(self, sock: zmq.Socket[bytes]) -> None:
        sock.close(linger=0)
        if self._auth is not None:
            self._auth.stop()
        self._ctx.term()

    # ------------------------------------------------------------------ threads

    def _watch(self) -> None:
        failing = False  # the backend's stop raised last time: logged once, tried again every poll
        while self._watching.is_set():
            silent = time.monotonic() - self._last_heard
            if self._session is not None and not self.robot.stopped and silent > self.heartbeat_timeout_s:
                try:  # a stop that raises once must not end the watchdog (it did: no later stop ever came)
                    self.robot.stop(f"heartbeat: nothing heard from the client for {silent * 1e3:.0f} ms")
                except Exception as exc:  # a backend is user code around a vendor SDK
                    if not failing:
                        log.error("watchdog: the robot backend's stop failed: %s: %s", type(exc).__name__, exc)
                    failing = True
                else:
                    failing = False
                    self.stats.watchdog_stops += 1
                    log.warning("watchdog stopped the arms after %.0f ms of silence", silent * 1e3)
            time.sleep(_POLL_MS / 1e3)

    def _serve(self) -> None:
        while self._serving.is_set():
            try:
                if not self._sock.poll(_POLL_MS):
                    continue
                frames = self._sock.recv_multipart()
            except zmq.ZMQError:
                return
            try:  # the robot's state read, checked and encoded: the backend's failure must not end this thread
                reply = self._handle(frames)
                data = None if reply is None else b"\x80garbage" if self.corrupt else encode(reply)
            except Exception as exc:  # (it did: every later request went unanswered, without a word)
                why = f"{type(exc).__name__}: {exc}"
                log.error("cannot answer a request: %s; stopping the arms", why)
                self._call(functools.partial(self.robot.stop, f"robot server: cannot report the robot's state: {why}"))
                continue
            if data is not None:
                if self.reply_delay_s > 0:
                    time.sleep(self.reply_delay_s)
                try:
                    self._sock.send_multipart([frames[0], data])
                except zmq.ZMQError:
                    return

    def _handle(self, frames: list[bytes]) -> State | None:
        self.stats.requests += 1
        if self.mute:
            return None
        if len(frames) != 2:
            self.stats.malformed += 1
            return None
        peer, data = frames
        try:
            msg = decode_request(data)
        except RobotLinkError as exc:
            self.stats.malformed += 1
            n = self.stats.malformed  # the first few, then one in a thousand: a peer can send millions
            if n <= _MALFORMED_LOGGED or n % 1000 == 0:
                more = f" ({n} malformed requests so far; logging one in 1000)" if n >= _MALFORMED_LOGGED else ""
                log.warning("%s%s", exc, more)
            return None
        if isinstance(msg, Hello):
            if peer == self._session and msg.seq <= self._last_seq:  # a replayed hello must not re-open old seqs
                self.stats.stale += 1
                return None
            self._session, self._last_seq = peer, msg.seq
            self._last_heard = time.monotonic()
            error = self._call(self.robot.resume)
            return self._state(msg.seq, error=f"cannot resume: {error}" if error else "")
        if peer != self._session:
            return self._state(msg.seq, error="no session: send hello first")
        elif msg.seq <= self._last_seq:
            self.stats.stale += 1
            return None
        self._last_seq = msg.seq
        self._last_heard = time.monotonic()
        return self._apply(msg)

    def _call(self, action: Callable[[], object]) -> str:
        """Runs a backend call; its failure (whatever the robot library raises) is the reply's error."""
        try:
            action()
        except Exception as exc:  # a backend is user code around a vendor SDK: the server must not die of it
            log.warning("robot backend: %s: %s", type(exc).__name__, exc)
            return f"{type(exc).__name__}: {exc}"
        return ""

    def _apply(self, msg: object) -> State:
        seq = getattr(msg, "seq", 0)
        if isinstance(msg, Stop):
            reason = msg.reason
            return self._state(seq, error=self._call(lambda: self.robot.stop(f"client: {reason}")))
        if isinstance(msg, Target):
            q = {k: np.asarray(v, dtype=np.float64) for k, v in msg.q.items()}
            error = self._misfit(q) or self._call(lambda: self.robot.command(q))
            if error:
                self.stats.refused += 1
                return self._state(seq, error=error)
            self.stats.accepted.append(msg)
            self.stats.accepted_total += 1
        return self._state(seq)

    def _misfit(self, q: dict[str, np.ndarray]) -> str:
        """Why targets do not fit the backend's arms (an unknown arm, a wrong joint count), or "": checked
        here, whatever the backend checks (a backend that checks nothing executed them)."""
        names = self.robot.joint_names()
        for arm, v in q.items():
            if arm not in names:
                return f"{arm!r} is not an arm of this server ({', '.join(names)})"
            if v.shape != (len(names[arm]),):
                return f"arm {arm!r} has {len(names[arm])} joints, the target gives {v.size}"
        return ""

    def _state(self, ack: int, *, error: str = "") -> State:
        q = {k: v.tolist() for k, v in self.robot.read().items()}
        faults = list(self.robot.faults())[-16:]
        names = {k: list(v) for k, v in self.robot.joint_names().items()}
        return State(
            seq=ack,
            ack=ack,
            accepted=not error,
            error=error[:500],
            q=q,
            joint_names=names,
            stopped=self.robot.stopped,
            faults=[f[:200] for f in faults],
        )
