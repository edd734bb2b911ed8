"""What several commands share: the ``--out`` / ``--overwrite`` pair, the board options and strict parsing of lists."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shapeservo._io import atomic_file, check_output, write_json
from shapeservo.errors import InputError

if TYPE_CHECKING:
    from shapeservo.scenario import Scenario
    from shapeservo.sweep.spec import Combination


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


def add_set_argument(p: argparse.ArgumentParser) -> None:
    """Adds ``--set KEY=VALUE`` (repeatable): one scenario key set to a TOML value."""
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help='set a scenario key to a TOML value (repeatable), e.g. noise.sigma_px=0 or control.method="fsi"; '
        "checked like the scenario file",
    )


def scenario_with_sets(
    name_or_path: str, sets: Sequence[str], *, command: str, reserved: Mapping[str, str]
) -> tuple[Scenario, Combination]:
    """The scenario with the ``--set`` assignments applied (one value each, keys checked as ``sweep`` does)."""
    from shapeservo.scenario import load_scenario
    from shapeservo.sweep.spec import check_keys, combinations, parse_set, resolve_scenario

    specs = [parse_set(text, reserved=reserved) for text in sets]
    keys = [spec.key for spec in specs]
    for spec in specs:
        if keys.count(spec.key) > 1:
            raise InputError(f"--set {spec.key} is given {keys.count(spec.key)} times; give it once")
        if len(spec.values) > 1:
            raise InputError(
                f"--set {spec.key}: one value per key in {command} "
                f"(several: shapeservo sweep ... --set {spec.key}=V1,V2)"
            )
    if not specs:
        return load_scenario(name_or_path), combinations([])[0]
    source = resolve_scenario(name_or_path)
    check_keys(source, specs)
    (combo,) = combinations(specs)
    try:
        return load_scenario(name_or_path, overrides=combo.overrides()), combo
    except InputError as exc:
        raise InputError(f"--set {combo.label}: {exc}") from exc
