"""``shapeservo cell-keys``: a fresh CURVE key pair for a robot server and for its client (the loop)."""

from __future__ import annotations

import argparse

NAME = "cell-keys"
HELP = "make CURVE keys for the robot link (server and client key pairs, the server's authorised clients)"
EXAMPLE = "shapeservo cell-keys keys/"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", help="new folder for the keys (refused if it exists and is not empty)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing key folder (one of key files only)")


def run(args: argparse.Namespace) -> int:
    from shapeservo.cell import require_cell_extra

    require_cell_extra()
    from shapeservo.cell.keys import make_keys

    folder = make_keys(args.folder, overwrite=args.overwrite)
    print(f"wrote {folder}/server.key, server.key_secret (robot side), client.key, client.key_secret (loop side)")
    print(f"the server accepts the public keys in {folder}/authorized_clients/; keep the *.key_secret files private")
    return 0
