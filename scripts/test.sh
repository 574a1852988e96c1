#!/usr/bin/env bash
# The test suite on a fresh machine: installs what the tests need (the Khronos glTF-Validator from
# npm, pinned by tests/gltf/package-lock.json), then runs every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v node >/dev/null 2>&1; then
  echo "node is required for the glTF validation tests (apt-get install nodejs npm)" >&2
  exit 1
fi
npm ci --prefix tests/gltf --no-audit --no-fund --loglevel=error
cargo test --workspace
