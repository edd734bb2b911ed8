"""The command-line pages of the documentation, rendered from the argparse parsers themselves."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

from shapeservo import cli


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise RuntimeError("shapeservo's parser has no subcommands")


def _cell(text: object) -> str:
    """Text safe inside a Markdown table cell."""
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("<", "&lt;").replace("\n", " ")


def _flags(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    takes_value = action.nargs != 0
    value = f" {action.metavar or action.dest.upper()}" if takes_value else ""
    return ", ".join(f"`{flag}{value}`" for flag in action.option_strings)


def _default(action: argparse.Action) -> str:
    if action.required or action.default in (None, False, argparse.SUPPRESS):
        return "required" if action.required else ""
    return f"`{action.default}`"


def _rows(parser: argparse.ArgumentParser) -> Iterator[str]:
    yield "| argument | description | default | choices |"
    yield "|---|---|---|---|"
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        choices = ", ".join(f"`{c}`" for c in action.choices) if action.choices else ""
        yield f"| {_flags(action)} | {_cell(action.help or '')} | {_default(action)} | {choices} |"


def command_page(name: str, parser: argparse.ArgumentParser) -> str:
    """One command's page: what it does, its arguments, an example and the exact ``--help`` text."""
    lines = [
        f"# shapeservo {name}",
        "",
        _cell(parser.description or ""),
        "",
        "```text",
        parser.format_usage().strip(),
        "```",
        "",
        "## Arguments",
        "",
        *_rows(parser),
        "",
        "## Example",
        "",
        "```bash",
        (parser.epilog or "").removeprefix("example:").strip(),
        "```",
        "",
        f"## `shapeservo {name} --help`",
        "",
        "```text",
        parser.format_help().rstrip(),
        "```",
        "",
    ]
    return "\n".join(lines)


def index_page(parser: argparse.ArgumentParser, names: list[str]) -> str:
    """The overview: every command with its one-line description, and the exit codes."""
    subs = _subparsers(parser)
    lines = ["# The command line", "", _cell(parser.description or ""), ""]
    lines += ["| command | what it does |", "|---|---|"]
    lines += [f"| [`shapeservo {n}`]({n}.md) | {_cell(subs[n].description or '')} |" for n in names]
    lines += ["", "```text", parser.format_help().rstrip(), "```", "", "## Exit codes", "", _exit_codes(), ""]
    return "\n".join(lines)


def _exit_codes() -> str:
    doc = cli.__doc__ or ""
    return doc.split("\n\n", 1)[1].strip() if "\n\n" in doc else doc


def cli_pages() -> Iterator[tuple[str, str]]:
    """``(path, markdown)`` for ``cli/index.md`` and each ``cli/NAME.md``, in :data:`shapeservo.cli.COMMANDS` order."""
    parser = cli.build_parser()
    subs = _subparsers(parser)
    names = [cmd.NAME for cmd in cli.COMMANDS]
    yield "cli/index.md", index_page(parser, names)
    for name in names:
        yield f"cli/{name}.md", command_page(name, subs[name])
