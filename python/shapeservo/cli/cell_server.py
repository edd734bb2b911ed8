"""``shapeservo cell-server``: the reference robot server driving a scenario's simulated arms (docs/real-cell.md)."""

from __future__ import annotations

import argparse
import time

NAME = "cell-server"
HELP = "the reference robot server: a scenario's simulated arms behind the CURVE-authenticated link"
EXAMPLE = "shapeservo cell-server a4-sheet --keys keys/ --bind tcp://127.0.0.1:5555"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in scenario or FILE.toml (the arms start at its initial configuration)")
    p.add_argument(
        "--keys", required=True, help="a `shapeservo cell-keys` folder (server.key_secret, authorized_clients/)"
    )
    p.add_argument(
        "--bind", default="tcp://127.0.0.1:5555", help="endpoint (default tcp://127.0.0.1:5555; port 0: any)"
    )
    p.add_argument("--heartbeat", type=float, default=0.5, help="stop the arms after this much silence, s")
    p.add_argument("--seconds", type=float, default=None, help="serve this long, then stop (default: until Ctrl-C)")
    p.add_argument("--log-every", type=int, default=0, metavar="N", help="print a line every N accepted targets")


def run(args: argparse.Namespace) -> int:
    from shapeservo.cell import require_cell_extra

    require_cell_extra()
    from shapeservo._validate import integer, real
    from shapeservo.cell.build import simulated_robot
    from shapeservo.cell.keys import ServerKeys
    from shapeservo.cell.server import RobotServer
    from shapeservo.scenario import load_scenario
    from shapeservo.sim.setup import build_setup

    heartbeat = real("--heartbeat", args.heartbeat, 0.0, lo_open=True)
    seconds = None if args.seconds is None else real("--seconds", args.seconds, 0.0, lo_open=True)
    every, logged = integer("--log-every", args.log_every, 0), 0  # before serving: it was checked after "serving"
    robot = simulated_robot(build_setup(load_scenario(args.scenario)))
    with RobotServer(
        robot, keys=ServerKeys.from_folder(args.keys, key="--keys"), bind=args.bind, heartbeat_timeout_s=heartbeat
    ) as srv:
        print(f"serving arms {', '.join(robot.arm_names)} on {srv.address}", flush=True)
        end = None if seconds is None else time.monotonic() + seconds
        while end is None or time.monotonic() < end:
            time.sleep(0.01)
            n = len(srv.stats.accepted)
            if every and n // every > logged:
                logged = n // every
                print(f"accepted {n} targets", flush=True)
    print(f"served {len(srv.stats.accepted)} targets; {srv.stats.watchdog_stops} watchdog stops")
    return 0
