#!/usr/bin/env bash
# Install the node tools the tests and benchmarks use (pinned in tools/package-lock.json) into tools/node_modules.
set -euo pipefail
cd "$(dirname "$0")/../tools"
if [ -d node_modules/gltf-validator ] && [ -d node_modules/three ]; then exit 0; fi
npm ci --no-audit --no-fund --loglevel=error
