# The documentation site: `pip install ".[docs]" && mkdocs serve` (or `mkdocs build --strict`).
# mkdocs rather than Sphinx: the existing pages (docs/*.md, benches/README.md) and the README are
# Markdown, and mkdocs builds them as they are, links included, without a second markup language;
# mkdocstrings (griffe) reads the docstrings and the _core.pyi stubs without importing the package.
# The command-line pages, the scenario schema and the benchmarks page are generated from the code
# at every build by docs_src/hooks.py, so they cannot drift from it.
site_name: shapeservo
site_description: Monocular visual shape tracking and servoing of deformable sheets
repo_url: https://github.com/shapeservo/shapeservo
edit_uri: blob/main/docs/
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

hooks:
  - docs_src/hooks.py

watch:
  - python/shapeservo
  - docs_src
  - benches/README.md

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Command line: cli/index.md  # docs_src/hooks.py adds one page per command below this one
  - Scenario file: scenario-schema.md
  - Results:
      - Simulation: simulation.md
      - Sweeps: sweeps.md
      - Perception: perception.md
      - A real cell: real-cell.md
      - Viewing: viewing.md
      - Benchmarks: benches.md
  - API reference:
      - shapeservo: api/index.md
      - Errors: api/errors.md
      - Scenarios: api/scenario.md
      - Perception: api/perception.md
      - The Rust core (_core): api/core.md
  - About and contributing: about.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:  # examples/*.py included as they are (tests/test_docs.py runs them)
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            extensions:
              - docs_src/griffe_rst_roles.py
            docstring_style: google
            members_order: source
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            merge_init_into_class: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
