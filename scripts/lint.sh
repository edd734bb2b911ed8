#!/usr/bin/env bash
# Every linter the project uses, in one place; .ci/run calls it.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
python -m ruff check python tests benches docs_src examples
python -m mypy python/shapeservo
python -m mypy.stubtest shapeservo._core
