"""The documentation site builds with warnings as errors, and its generated pages cover the code.

The expectations come from the code (the argparse parsers, the pydantic scenario models, the
package's ``__all__``), not from lists in this file. Under CI=true a missing mkdocs fails.
"""

from __future__ import annotations

import argparse
import html
import importlib.util
import os
import re
import subprocess
import sys
import typing
from collections.abc import Iterator
from pathlib import Path

import pytest
import shapeservo
from pydantic import BaseModel
from shapeservo import _core
from shapeservo.cli import build_parser
from shapeservo.scenario_schema import ScenarioFile
from shapeservo.sim.mujoco_config import MujocoConfig

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if importlib.util.find_spec("mkdocs") is None:
        if os.environ.get("CI") == "true":
            pytest.fail('mkdocs is not installed (pip install ".[docs]"), and CI=true')
        pytest.skip('mkdocs is not installed (pip install ".[docs]")')
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "WARNING" not in proc.stderr, proc.stderr
    return out


def _page(site: Path, name: str) -> str:
    return html.unescape((site / name / "index.html").read_text(encoding="utf-8"))


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_command_has_a_page_with_every_option(site: Path) -> None:
    subs = _subcommands()
    assert len(subs) >= 10
    index = _page(site, "cli")
    for name, parser in subs.items():
        assert f'href="{name}/"' in index, name
        raw = (site / "cli" / name / "index.html").read_text(encoding="utf-8")
        page = html.unescape(raw)
        text = " ".join(html.unescape(re.sub(r"<[^>]+>", "", raw)).split())  # the page's text, tags removed
        assert f"shapeservo {name}" in page
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for flag in action.option_strings or [action.metavar or action.dest]:
                assert f"<code>{flag}" in page, (name, flag)
            assert action.help, (name, action.dest)  # every option says what it does
            assert " ".join(action.help.replace("`", "").split()) in text, (name, action.help)


def _models(annotation: object) -> Iterator[tuple[type[BaseModel], str]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation, ""
        return
    args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    suffix = "[]" if origin is list else ".NAME" if origin is dict else ""
    for arg in args[-1:] if suffix else args:
        yield from ((m, suffix + s) for m, s in _models(arg))


def _keys(model: type[BaseModel], prefix: str = "") -> Iterator[str]:
    for name, field in model.model_fields.items():
        path = f"{prefix}.{name}" if prefix else name
        yield path
        for sub, suffix in _models(field.annotation):
            yield from _keys(sub, path + suffix)


def test_schema_page_lists_every_scenario_key(site: Path) -> None:
    keys = list(_keys(ScenarioFile))
    assert "world.mujoco" in keys  # a free table in ScenarioFile, checked by MujocoConfig
    keys += [f"world.mujoco.{k}" for k in MujocoConfig.model_fields]
    assert len(keys) > 60
    page = _page(site, "scenario-schema")
    missing = [k for k in keys if f"<code>{k}</code>" not in page]
    assert not missing
    for table in ("TemplateTable", "ArmTable", "ControlTable", "MujocoConfig"):  # a section per model, with a row
        assert f'id="{table.lower()}"' in page


def test_api_reference_has_every_public_name_and_the_core_stubs(site: Path) -> None:
    api = _page(site, "api")
    missing = [n for n in shapeservo.__all__ if not n.startswith("_") and f'id="shapeservo.{n}"' not in api]
    assert not missing
    core = _page(site, "api/core")
    public = [n for n in vars(_core) if not n.startswith("_") and callable(getattr(_core, n))]
    assert {"TemplateCore", "TrackerCore", "rigid_fit"} <= set(public)
    assert not [n for n in public if f'id="shapeservo._core.{n}"' not in core]


def test_method_page_has_the_papers_equations(site: Path) -> None:
    page = _page(site, "method")
    for eq in ("\\tag{1}", "\\tag{2}", "\\tag{3}"):
        assert eq in page
    assert page.count('class="arithmatex"') > 30


def test_the_first_script_prints_what_getting_started_shows() -> None:
    text = (ROOT / "docs" / "getting-started.md").read_text(encoding="utf-8")
    shown = re.search(r"\$ python examples/first_track.py\n(.*?)```", text, re.S)
    assert shown is not None
    proc = subprocess.run(
        [sys.executable, "examples/first_track.py"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == shown.group(1).strip()
