"""The robot link over 127.0.0.1: authentication, deadlines, sequence numbers, malformed input, the watchdog.

Every server is started by the test on 127.0.0.1 (a free port) and closed by it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pytest
import zmq
from shapeservo.cell.keys import ClientKeys, ServerKeys, make_keys
from shapeservo.cell.link import LinkRobot
from shapeservo.cell.messages import MAX_MESSAGE_BYTES, Hello, State, Target, encode
from shapeservo.cell.server import RobotServer
from shapeservo.errors import InputError, RobotLinkError, SafetyStopError

DEADLINE_S = 0.05


class RecordingArm:
    """A one-arm backend that records every command it executes."""

    arm_names = ("arm",)

    def __init__(self) -> None:
        self.q = np.zeros(3)
        self.executed: list[np.ndarray] = []
        self._stopped = False
        self._faults: list[str] = []

    def joint_names(self) -> dict[str, tuple[str, ...]]:
        return {"arm": ("j0", "j1", "j2")}

    def read(self) -> dict[str, np.ndarray]:
        return {"arm": self.q.copy()}

    def command(self, q: Mapping[str, np.ndarray]) -> None:
        if self._stopped:
            raise SafetyStopError("stopped")
        self.q = np.asarray(q["arm"], dtype=np.float64)
        self.executed.append(self.q.copy())

    def stop(self, reason: str) -> None:
        self._stopped = True
        self._faults.append(reason)

    def resume(self) -> None:
        self._stopped = False

    @property
    def stopped(self) -> bool:
        return self._stopped

    def faults(self) -> tuple[str, ...]:
        return tuple(self._faults)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_keys(tmp_path_factory.mktemp("cell") / "keys")


@pytest.fixture
def server(keys: Path) -> Iterator[RobotServer]:
    with RobotServer(RecordingArm(), keys=ServerKeys.from_folder(keys), heartbeat_timeout_s=0.2) as srv:
        yield srv


def _client(server: RobotServer, keys: Path) -> LinkRobot:
    return LinkRobot(server.address, keys=ClientKeys.from_folder(keys), deadline_s=DEADLINE_S)


def _raw_dealer(ctx: zmq.Context[zmq.Socket[bytes]], address: str, keys: ClientKeys | None) -> zmq.Socket[bytes]:
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    if keys is not None:
        sock.curve_secretkey, sock.curve_publickey, sock.curve_serverkey = keys.secret, keys.public, keys.server_public
    sock.connect(address)
    return sock


def test_commands_reach_the_arm_and_the_state_comes_back(server: RobotServer, keys: Path) -> None:
    with _client(server, keys) as robot:
        assert robot.arm_names == ("arm",) and robot.joint_names() == {"arm": ("j0", "j1", "j2")}
        for k in range(20):
            robot.command({"arm": np.array([0.01 * k, 0.0, -0.01 * k])})
        np.testing.assert_allclose(robot.read()["arm"], [0.19, 0.0, -0.19])
    arm = server.robot
    assert isinstance(arm, RecordingArm)
    assert len(arm.executed) == 20 and len(server.stats.accepted) == 20


@pytest.mark.parametrize("intruder", ["wrong key", "no encryption"])
def test_unauthenticated_clients_move_nothing_in_1000_commands(server: RobotServer, keys: Path, intruder: str) -> None:
    good = ClientKeys.from_folder(keys)
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    bad_keys = ClientKeys.generate(good.server_public) if intruder == "wrong key" else None
    sock = _raw_dealer(ctx, server.address, bad_keys)
    tries = [encode(Hello(seq=1))] + [encode(Target(seq=k + 2, q={"arm": [0.5, 0.5, 0.5]})) for k in range(1000)]
    queued = 0
    for data in tries:  # a failed handshake leaves no peer: a send is either queued or refused at once
        try:
            sock.send(data, zmq.NOBLOCK)
            queued += 1
        except zmq.Again:
            pass
    replies = sum(1 for _ in range(20) if sock.poll(10))
    sock.close()
    ctx.term()
    arm = server.robot
    assert isinstance(arm, RecordingArm)
    assert (len(arm.executed), len(server.stats.accepted), server.stats.requests, replies) == (0, 0, 0, 0)
    with pytest.raises(RobotLinkError, match="keys do not match"):
        LinkRobot(server.address, keys=ClientKeys.generate(good.server_public), deadline_s=0.05)


def test_a_server_that_stops_answering_is_reported_within_the_deadline(server: RobotServer, keys: Path) -> None:
    with _client(server, keys) as robot:
        robot.command({"arm": np.zeros(3)})
        server.mute = True
        t0 = time.monotonic()
        with pytest.raises(RobotLinkError, match="no reply to target"):
            robot.command({"arm": np.full(3, 0.1)})
        assert time.monotonic() - t0 < 2 * DEADLINE_S


def test_late_replies_are_refused_then_ignored_by_sequence_number(server: RobotServer, keys: Path) -> None:
    server.heartbeat_timeout_s = 2.0
    with _client(server, keys) as robot:
        server.reply_delay_s = 3 * DEADLINE_S
        with pytest.raises(RobotLinkError, match="within 50 ms"):
            robot.read()
        server.reply_delay_s = 0.0
        time.sleep(4 * DEADLINE_S)  # the late reply arrives and waits in the socket
        robot.command({"arm": np.full(3, 0.2)})
        assert robot.stale_replies == 1
        np.testing.assert_allclose(robot.read()["arm"], 0.2)


def _acks_and_moves(
    server: RobotServer, keys: Path, sent: list[Hello | Target], replies: int = 3
) -> tuple[list[int], list[float]]:
    """Sends ``sent`` on one authenticated socket; the acks of the replies (up to ``replies``) and the first
    joint of every command the arm executed."""
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = _raw_dealer(ctx, server.address, ClientKeys.from_folder(keys))
    for m in sent:
        sock.send(encode(m))
    acks = [State.model_validate_json(sock.recv()).ack for _ in range(replies) if sock.poll(500)]
    sock.close()
    ctx.term()
    arm = server.robot
    assert isinstance(arm, RecordingArm)
    return acks, [float(q[0]) for q in arm.executed]


def test_the_server_ignores_duplicated_and_out_of_order_requests(server: RobotServer, keys: Path) -> None:
    sent: list[Hello | Target] = [Hello(seq=1), Target(seq=5, q={"arm": [0.1, 0, 0]})]
    sent += [Target(seq=5, q={"arm": [0.9, 0, 0]}), Target(seq=3, q={"arm": [0.8, 0, 0]})]
    sent += [Target(seq=6, q={"arm": [0.2, 0, 0]})]
    acks, moves = _acks_and_moves(server, keys, sent)
    assert acks == [1, 5, 6] and server.stats.stale == 2
    np.testing.assert_allclose(moves, [0.1, 0.2])


def _fake_server(replies: list[bytes]) -> tuple[str, threading.Thread, zmq.Context[zmq.Socket[bytes]]]:
    """A plain ROUTER that answers the first request (hello) properly, then each later one with ``replies``."""
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")

    def serve() -> None:
        peer, data = sock.recv_multipart()
        hello = json.loads(data)
        state = State(seq=1, ack=hello["seq"], accepted=True, q={"arm": [0.0]}, joint_names={"arm": ["j0"]})
        sock.send_multipart([peer, encode(state)])
        if sock.poll(2000):
            peer, _ = sock.recv_multipart()
            for r in replies:
                sock.send_multipart([peer, r])
        time.sleep(0.2)
        sock.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return f"tcp://127.0.0.1:{port}", thread, ctx


def _state(ack: int, q: float) -> bytes:
    return encode(State(seq=ack, ack=ack, accepted=True, q={"arm": [q]}, joint_names={"arm": ["j0"]}))


def test_the_client_ignores_duplicated_and_stale_replies() -> None:
    address, thread, ctx = _fake_server([_state(1, 9.0), _state(1, 9.0), _state(0, 8.0), _state(2, 0.5)])
    with LinkRobot(address, keys=None, deadline_s=0.5) as robot:
        np.testing.assert_allclose(robot.read()["arm"], [0.5])
        assert robot.stale_replies == 3
    thread.join()
    ctx.term()


@pytest.mark.parametrize(
    ("reply", "match"),
    [
        (b"{not json", "malformed reply"),
        (b'{"v":1,"type":"state","seq":2,"t":0,"ack":2,"accepted":true,"q":{"arm":[NaN]}}', "finite"),
        (b'{"v":1,"type":"state","seq":2,"t":0,"ack":2,"accepted":true,"q":{},"exec":"rm -rf"}', "Extra"),
        (b" " * (MAX_MESSAGE_BYTES + 1), "bytes refused"),
    ],
)
def test_malformed_or_oversized_replies_are_refused(reply: bytes, match: str) -> None:
    address, thread, ctx = _fake_server([reply])
    with LinkRobot(address, keys=None, deadline_s=0.5) as robot, pytest.raises(RobotLinkError, match=match):
        robot.read()
    thread.join()
    ctx.term()


def test_malformed_or_oversized_requests_move_nothing(server: RobotServer, keys: Path) -> None:
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = _raw_dealer(ctx, server.address, ClientKeys.from_folder(keys))
    sock.send(encode(Hello(seq=1)))
    assert sock.poll(1000)
    sock.recv()
    bad = [b"\x80\x04pickle", b'{"v":1,"type":"target","seq":2,"t":0,"q":{"arm":[1e999,0,0]}}']
    bad += [b'{"v":1,"type":"target","seq":3,"t":0,"q":{"arm":[true,0,0]}}', b"[" * (MAX_MESSAGE_BYTES + 10)]
    for b in bad:
        sock.send(b)
    time.sleep(0.1)
    sock.close()
    ctx.term()
    arm = server.robot
    assert isinstance(arm, RecordingArm)
    assert server.stats.malformed == 4 and arm.executed == []


def test_the_watchdog_stops_the_arm_when_the_client_falls_silent(server: RobotServer, keys: Path) -> None:
    with _client(server, keys) as robot:
        robot.command({"arm": np.full(3, 0.1)})
        time.sleep(server.heartbeat_timeout_s + 0.1)
        assert server.robot.stopped and "heartbeat" in server.robot.faults()[-1]
        with pytest.raises(SafetyStopError, match="refused"):
            robot.command({"arm": np.full(3, 0.2)})
        robot.resume()  # a new session (hello) clears the stop
        robot.command({"arm": np.full(3, 0.3)})
        np.testing.assert_allclose(robot.read()["arm"], 0.3)


def test_a_killed_server_leaves_the_watchdog_to_stop_the_arm(server: RobotServer, keys: Path) -> None:
    with _client(server, keys) as robot:
        robot.command({"arm": np.full(3, 0.1)})
        server.kill()
        with pytest.raises(RobotLinkError, match="no reply"):
            robot.command({"arm": np.full(3, 0.2)})
        time.sleep(server.heartbeat_timeout_s + 0.1)
        assert server.robot.stopped and len(server.stats.accepted) == 1


def test_bad_key_files_and_binds_are_refused(keys: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="server_secret"):
        ServerKeys.load(keys / "server.key", keys / "authorized_clients")
    (tmp_path / "junk.key_secret").write_text("not a certificate")
    with pytest.raises(InputError, match="client_secret"):
        ClientKeys.load(tmp_path / "junk.key_secret", keys / "server.key")
    with pytest.raises(InputError, match=r"127\.0\.0\.1 only"):
        RobotServer(RecordingArm(), keys=None, insecure=True, bind="tcp://0.0.0.0:0")
    with pytest.raises(InputError, match="needs CURVE keys"):
        RobotServer(RecordingArm(), keys=None)
    # ZeroMQ took port 99999 as 34463 (mod 65536), and 256.1.1.1 as a server that does not answer
    with pytest.raises(InputError, match=r"bind = 'tcp://127\.0\.0\.1:99999': port 99999 is out of range: 0-65535"):
        RobotServer(RecordingArm(), keys=None, insecure=True, bind="tcp://127.0.0.1:99999")
    client = ClientKeys.from_folder(keys)
    with pytest.raises(InputError, match=r"port 110736 is out of range: 1-65535"):
        LinkRobot("tcp://127.0.0.1:110736", keys=client)
    with pytest.raises(InputError, match=r"256\.1\.1\.1 is not an IP address"):
        LinkRobot("tcp://256.1.1.1:5555", keys=client)


def test_a_secret_key_open_to_others_is_refused(keys: Path, tmp_path: Path) -> None:
    import shutil

    shutil.copytree(keys, tmp_path / "keys")
    secret = tmp_path / "keys" / "client.key_secret"
    secret.chmod(0o644)  # was used without a word
    with pytest.raises(
        InputError, match=r"client_secret = .*: the secret key is open to others \(mode 644\); chmod 600"
    ):
        ClientKeys.from_folder(tmp_path / "keys")
    secret.chmod(0o600)
    assert ClientKeys.from_folder(tmp_path / "keys").secret == ClientKeys.from_folder(keys).secret


class FailingArm(RecordingArm):
    """A backend whose robot library raises its own exceptions (not shapeservo's)."""

    def command(self, q: Mapping[str, np.ndarray]) -> None:
        if float(np.asarray(q["arm"])[0]) > 0.5:
            raise RuntimeError("libfranka: communication_constraints_violation")
        super().command(q)

    def resume(self) -> None:
        if self._faults:
            raise OSError("controller in reflex mode")
        super().resume()


def test_a_failing_robot_library_is_reported_and_the_server_keeps_serving(keys: Path) -> None:
    arm = FailingArm()
    srv = RobotServer(arm, keys=ServerKeys.from_folder(keys), heartbeat_timeout_s=2.0)
    with srv.start(), _client(srv, keys) as robot:
        with pytest.raises(SafetyStopError, match="RuntimeError: libfranka: communication_constraints_violation"):
            robot.command({"arm": np.array([0.9, 0, 0])})
        robot.command({"arm": np.array([0.1, 0, 0])})  # the server still serves
        robot.stop("test")
        with pytest.raises(SafetyStopError, match="OSError: controller in reflex mode"):
            robot.resume()
        assert srv.stats.refused == 1 and len(arm.executed) == 1


class FlakyArm(RecordingArm):
    """A backend whose read raises on the chosen calls and whose stop raises on the first ``stop_failures``."""

    def __init__(self, bad_reads: set[int], stop_failures: int = 0) -> None:
        super().__init__()
        self.reads, self.bad_reads, self.stop_failures = 0, bad_reads, stop_failures

    def read(self) -> dict[str, np.ndarray]:
        self.reads += 1
        if self.reads in self.bad_reads:
            raise OSError("controller connection reset")
        return super().read()

    def stop(self, reason: str) -> None:
        if self.stop_failures > 0:
            self.stop_failures -= 1
            raise RuntimeError("libfranka: cannot stop now")
        super().stop(reason)


def test_a_backend_read_that_fails_once_stops_the_arm_and_the_server_keeps_answering(keys: Path) -> None:
    # the reply thread died of it: every later request went unanswered, without a word
    arm = FlakyArm(bad_reads={3})
    with (
        RobotServer(arm, keys=ServerKeys.from_folder(keys), heartbeat_timeout_s=2.0) as srv,
        _client(srv, keys) as robot,
    ):
        robot.read()  # read 2 (the hello's reply was read 1)
        with pytest.raises(RobotLinkError, match="no reply to heartbeat"):
            robot.read()  # read 3 fails on the server: no reply, and the arm is stopped
        assert arm.stopped and "cannot report the robot's state: OSError" in arm.faults()[-1]
        np.testing.assert_allclose(robot.read()["arm"], 0.0)  # still answering


def test_the_watchdog_retries_a_stop_that_failed(keys: Path) -> None:
    # one failed stop ended the watchdog thread: a client that then fell silent was never stopped
    arm = FlakyArm(bad_reads=set(), stop_failures=1)
    with RobotServer(arm, keys=ServerKeys.from_folder(keys), heartbeat_timeout_s=0.2) as srv:
        robot = _client(srv, keys)
        deadline = time.monotonic() + 3.0
        while not arm.stopped and time.monotonic() < deadline:
            time.sleep(0.02)
        robot.close()
        assert arm.stopped and arm.stop_failures == 0 and srv.stats.watchdog_stops == 1


def test_a_server_closes_when_the_backend_cannot_stop(keys: Path) -> None:
    srv = RobotServer(FlakyArm(bad_reads=set(), stop_failures=1), keys=ServerKeys.from_folder(keys)).start()
    srv.close()  # raised the backend's RuntimeError, leaving the threads and the socket open
    assert not any(t.is_alive() for t in srv._threads)


def test_the_client_refuses_targets_it_can_check_and_sends_nothing(server: RobotServer, keys: Path) -> None:
    with _client(server, keys) as robot:
        before = server.stats.requests
        for q, match in [
            ({"ghost": np.zeros(3)}, r"'ghost' is not an arm of the robot server \(arm\)"),
            ({"arm": np.zeros(2)}, r"targets\['arm'\] must have shape \(3\), got \(2,\)"),
            ({"arm": [0.0, np.nan, 0.0]}, r"targets\['arm'\] contains a non-finite value"),
            ({"arm": "abc"}, r"targets\['arm'\] must be a real numeric array"),
            ([0.0, 0.0, 0.0], r"targets must map arm names to joint arrays, got list"),
            ({}, r"targets must map arm names to joint arrays"),
        ]:
            with pytest.raises(InputError, match=match):
                robot.command(q)  # type: ignore[arg-type]
        assert server.stats.requests == before, "nothing was sent"


def test_a_stop_the_server_refused_is_logged(keys: Path, caplog: pytest.LogCaptureFixture) -> None:
    arm = FlakyArm(bad_reads=set(), stop_failures=1)
    with (
        RobotServer(arm, keys=ServerKeys.from_folder(keys), heartbeat_timeout_s=2.0) as srv,
        _client(srv, keys) as robot,
    ):
        robot.stop("test")  # the server answered accepted = false; the client took it for a stop
    assert "stop refused by the robot server: RuntimeError: libfranka: cannot stop now" in caplog.text


def test_a_replayed_hello_cannot_reopen_old_sequence_numbers(server: RobotServer, keys: Path) -> None:
    sent: list[Hello | Target] = [Hello(seq=100), Target(seq=200, q={"arm": [0.2, 0, 0]})]
    sent += [Hello(seq=1), Target(seq=150, q={"arm": [0.1, 0, 0]})]
    acks, moves = _acks_and_moves(server, keys, sent)
    assert acks == [100, 200], "the replayed hello and the old target get no reply"
    np.testing.assert_allclose(moves, [0.2])  # seq 150 after 200 moved the arm back


def test_a_hello_whose_joint_names_do_not_match_its_arms_is_refused() -> None:
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")

    def serve() -> None:
        if sock.poll(2000):
            peer, data = sock.recv_multipart()
            state = State(seq=1, ack=json.loads(data)["seq"], accepted=True, q={"left": [0.0]}, joint_names={})
            sock.send_multipart([peer, encode(state)])

    thread = threading.Thread(target=serve)
    thread.start()
    try:  # it was accepted, and the first read() was a KeyError traceback (from `servo`)
        with pytest.raises(RobotLinkError, match=r"names the joints of arms \[\] and reports the joints of \['left'\]"):
            LinkRobot(f"tcp://127.0.0.1:{port}", keys=None, deadline_s=0.5)
    finally:
        thread.join()
        sock.close()
        ctx.term()


def test_link_arguments_are_checked() -> None:
    with pytest.raises(InputError, match=r"'\*' \(every interface\) is for binding"):
        LinkRobot("tcp://*:5555", keys=None)  # ZeroMQ's "Invalid argument" traceback from `servo`
    with pytest.raises(InputError, match=r"deadline_s = 1000000000.0 is out of range"):
        LinkRobot("tcp://127.0.0.1:5555", keys=None, deadline_s=1e9)  # an OverflowError
    with pytest.raises(InputError, match=r"keys must be a ClientKeys, got str"):
        LinkRobot("tcp://127.0.0.1:5555", keys="keys/")  # type: ignore[arg-type]


def test_the_server_refuses_targets_that_do_not_fit_its_arms(server: RobotServer, keys: Path) -> None:
    # a backend that checks nothing (this one) executed 2- and 32-joint targets, and an unknown arm was dropped
    sent: list[Hello | Target] = [Hello(seq=1), Target(seq=2, q={"arm": [0.1, 0.0]})]
    sent += [Target(seq=3, q={"arm": [0.2, 0.0, 0.0], "evil": [1.0]}), Target(seq=4, q={"arm": [0.3, 0.0, 0.0]})]
    acks, moves = _acks_and_moves(server, keys, sent, replies=4)
    assert acks == [1, 2, 3, 4] and server.stats.refused == 2
    np.testing.assert_allclose(moves, [0.3])


def test_a_flood_of_malformed_requests_logs_one_in_a_thousand(
    server: RobotServer, keys: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # an authenticated peer's 3,509 bad requests printed 3,509 lines on cell-server's stderr
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = _raw_dealer(ctx, server.address, ClientKeys.from_folder(keys))
    for _ in range(2500):
        sock.send(b"not json")
    deadline = time.monotonic() + 10.0
    while server.stats.malformed < 2500 and time.monotonic() < deadline:
        time.sleep(0.01)
    sock.close()
    ctx.term()
    lines = [r for r in caplog.records if r.name == "shapeservo.cell.server"]
    assert server.stats.malformed == 2500 and len(lines) == 12  # the first 10, then the 1000th and the 2000th
    assert "(2000 malformed requests so far; logging one in 1000)" in lines[-1].getMessage()
