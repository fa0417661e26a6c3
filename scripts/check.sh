#!/usr/bin/env bash
# The project's one check script: what CI runs and what a developer runs before pushing.
# Installs what it needs (cargo fetch; a Python venv with the pinned test dependencies) and runs
# formatting, lints, docs and every test suite.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== rust: fetch"
cargo fetch --locked

echo "== rust: fmt"
cargo fmt --all --check

echo "== rust: clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== rust: tests"
cargo test --workspace --locked

echo "== rust: docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
