#!/usr/bin/env bash
# The project's one check script: what CI runs and what a developer runs before pushing.
# Installs what it needs (cargo fetch; a Python venv, .venv, with the pinned test dependencies of
# requirements-test.txt) and runs formatting, lints, docs, stub checks and every test suite.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== rust: fetch"
cargo fetch --locked

echo "== rust: fmt"
cargo fmt --all --check

echo "== rust: clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings

# The tests and the test wheel share the `ci` profile (Cargo.toml): one optimised build of the
# dependencies for both.
echo "== rust: tests (profile ci)"
cargo test --workspace --locked --profile ci

echo "== rust: docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked

# ---------------------------------------------------------------------------------------------
# Python: the `virl` wheel (bindings/) against the pinned test dependencies.
# shellcheck source=scripts/python_env.sh
source scripts/python_env.sh

echo "== python: lint and format (ruff)"
"$VENV/bin/ruff" check bindings/python tests benchmarks examples
"$VENV/bin/ruff" format --check bindings/python tests benchmarks examples

build_wheel ci

echo "== python: stubs (stubtest) and types (mypy)"
# Run from outside the repo so the installed wheel, not bindings/python, is what gets imported.
(cd "$(mktemp -d)" && "$VENV/bin/python" -m mypy.stubtest virl._native)
"$VENV/bin/python" -m mypy bindings/python/virl

echo "== python: tests"
# pytest exits 5 when it collects no test: that must fail the check, not pass it.
set +e
"$VENV/bin/python" -m pytest -p no:cacheprovider tests
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
[ "$rc" -eq 0 ] || exit "$rc"

echo "== virl: full ResNet-18 against torchvision (fixture generated here, not committed)"
FIXTURE="$(mktemp -d)/resnet18.safetensors"
"$VENV/bin/python" virl/tests/fixtures/gen_resnet.py --full "$FIXTURE"
# --workspace and --profile ci keep the build of the test step above, so nothing is rebuilt.
VIRL_RESNET18_FIXTURE="$FIXTURE" cargo test --workspace --locked --profile ci --test resnet_parity -- --ignored
rm -f "$FIXTURE"
