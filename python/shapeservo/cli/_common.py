"""What several commands share: the ``--out`` / ``--overwrite`` pair, the board options and strict parsing of lists."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shapeservo._io import atomic_file, check_output, write_json
from shapeservo.errors import InputError


def add_output(p: argparse.ArgumentParser, help: str, *, required: bool = False) -> None:
    """Adds ``--out`` (with ``help``) and ``--overwrite`` (replace an existing output)."""
    p.add_argument("--out", required=required, help=help)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out (refused otherwise)")


def check_json_out(args: argparse.Namespace) -> Path | None:
    """``--out`` as a JSON file path checked before the work (absent, or a file with ``--overwrite``)."""
    if not args.out:
        return None
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise InputError(f"--out {out} must be a .json file")
    return check_output(out, overwrite=args.overwrite, kind="file")


def write_json_out(path: Path, data: Any, *, overwrite: bool) -> None:
    """Writes ``data`` as strict JSON to ``path`` atomically and says so."""
    with atomic_file(path, overwrite=overwrite) as tmp:
        write_json(tmp, data)
    print(f"wrote {path}")


#: The ChArUco dictionary of ``--dict`` unless it is given.
CHARUCO_DICT = "DICT_4X4_50"


def add_charuco_options(p: argparse.ArgumentParser, *, marker: float | None) -> None:
    """``--marker`` (default ``marker``; None: needed with a ChArUco board) and ``--dict``, for ChArUco boards."""
    default = "needed for --board charuco" if marker is None else f"default: {marker}"
    p.add_argument("--marker", type=float, default=None, help=f"ChArUco marker side in metres ({default})")
    p.add_argument("--dict", default=None, help=f"ChArUco dictionary (default: {CHARUCO_DICT})")


def refuse_given(args: argparse.Namespace, options: Sequence[str], why: str) -> None:
    """Refuses any of ``options`` (``--name``, default None) that was given, saying ``why`` it has no effect here."""
    given = [o for o in options if getattr(args, o.lstrip("-").replace("-", "_")) is not None]
    if given:
        raise InputError(f"{' and '.join(given)}: {why}")


def charuco_options(args: argparse.Namespace, *, marker: float | None) -> tuple[float, str]:
    """The marker side (0 where none is given and none is ``marker``) and the dictionary of a ChArUco board;
    refused for a chessboard, which has neither."""
    if args.board == "chessboard":
        refuse_given(args, ("--marker", "--dict"), "for --board charuco only (a chessboard has no markers)")
    side = args.marker if args.marker is not None else marker
    return (0.0 if side is None else float(side)), (args.dict or CHARUCO_DICT)


def int_list(name: str, text: str) -> list[int]:
    """A comma-separated list of integers (``1,2,5``); InputError naming the bad item."""
    items = [v.strip() for v in str(text).split(",") if v.strip()]
    out = []
    for item in items:
        try:
            out.append(int(item))
        except ValueError:
            raise InputError(f"{name}: {item!r} is not an integer (expected e.g. 1,2,5)") from None
    if not out:
        raise InputError(f"{name} must list at least one integer")
    return out
