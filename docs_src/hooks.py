"""mkdocs hooks: pages generated from the code at every build, so they cannot drift from it.

* ``cli/index.md`` and one ``cli/NAME.md`` per command, from the argparse parsers
  (:func:`shapeservo.cli.build_parser`);
* ``scenario-schema.md``, from the pydantic models that validate a scenario file
  (:class:`shapeservo.scenario_schema.ScenarioFile`, and the ``[world.mujoco]`` table's
  :class:`shapeservo.sim.mujoco_config.MujocoConfig`);
* ``benches.md``, the text of ``benches/README.md`` (kept where it is, beside the benchmarks).

Nothing is written into ``docs/``: the pages exist only in the build (``File.generated``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files

sys.path.insert(0, str(Path(__file__).parent))

from cli_pages import cli_pages
from schema_page import schema_page

ROOT = Path(__file__).resolve().parent.parent


def on_config(config: MkDocsConfig, **_: Any) -> MkDocsConfig:
    """Puts one nav entry per command under the ``cli/index.md`` entry, in ``COMMANDS`` order."""
    pages: list[Any] = ["cli/index.md"]
    pages += [{f"shapeservo {path[4:-3]}": path} for path, _text in cli_pages() if path != "cli/index.md"]
    nav = config.nav or []
    for i, item in enumerate(nav):
        if isinstance(item, dict) and list(item.values()) == ["cli/index.md"]:
            nav[i] = {next(iter(item)): pages}
    return config


def on_files(files: Files, config: MkDocsConfig, **_: Any) -> Files:
    """Adds the generated pages to the build."""
    pages = dict(cli_pages())
    pages["scenario-schema.md"] = schema_page()
    pages["benches.md"] = (ROOT / "benches" / "README.md").read_text(encoding="utf-8")
    for path, text in pages.items():
        files.append(File.generated(config, path, content=text))
    return files
