"""``shapeservo view``: open a recording in the Rerun viewer, or serve Rerun's web viewer on 127.0.0.1."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys

from shapeservo.cli._common import refuse_given

NAME = "view"
HELP = 'open a Rerun recording (.rrd) in the viewer, or in a browser with --web (needs "shapeservo[viz]")'
EXAMPLE = "shapeservo view run.rrd --web"
WEB_PORT, GRPC_PORT = 9090, 9876  # --web's ports unless --port / --grpc-port say otherwise


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="a .rrd written by simulate/track --record")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    p.add_argument("--port", type=int, default=None, help=f"--web: the web viewer's HTTP port (default {WEB_PORT})")
    p.add_argument(
        "--grpc-port", type=int, default=None, help=f"--web: the port the recording is served on (default {GRPC_PORT})"
    )


def run(args: argparse.Namespace) -> int:
    from shapeservo.errors import RunError
    from shapeservo.viz.server import check_display, check_port, check_recording, serve_web, stop, web_url

    if not args.web:
        refuse_given(args, ("--port", "--grpc-port"), "for --web only (the native viewer opens no port)")
        path = check_recording(args.recording)
        try:  # without a display the viewer printed its log and a winit error, then exited 1
            check_display()
        except RunError as exc:
            raise RunError(f"{exc}; serve it to a browser instead: shapeservo view {path} --web") from exc
        return subprocess.call([sys.executable, "-m", "rerun", str(path)])
    path = check_recording(args.recording)
    port = WEB_PORT if args.port is None else args.port
    grpc_port = GRPC_PORT if args.grpc_port is None else args.grpc_port
    check_port(port, "--port")
    check_port(grpc_port, "--grpc-port")
    if port == grpc_port:
        from shapeservo.errors import InputError

        raise InputError(f"--port and --grpc-port are both {port}; give two different ports")
    proc = serve_web(path, port=port, grpc_port=grpc_port)
    # SIGTERM (kill, a test's terminate()) ends the server too, as Ctrl-C does
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    print(f"serving {path} at {web_url(port, grpc_port)}  (Ctrl-C stops)", flush=True)
    try:
        return proc.wait()
    finally:
        stop(proc)
