#!/usr/bin/env bash
# The test command (README Quick start and .ci/run both call this): lint, then the whole test suite.
# Installs the pinned node tools (Khronos validator, three.js, peers) into tools/node_modules if missing.
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v npm >/dev/null 2>&1; then
  bash scripts/setup-node.sh
else
  echo "npm not found: glTF validator and three.js tests will be skipped" >&2
fi
python -m ruff check kfusd tests bench
python -m ruff format --check kfusd tests bench
# The suite starts many fresh interpreters (CLI, start-up probes): with bytecode writing off, each recompiles
# kfusd's sources (one import probe: 12 s -> 132 s). Python's default is to write it (into the clone's __pycache__).
unset PYTHONDONTWRITEBYTECODE
python -m pytest -q "$@"
