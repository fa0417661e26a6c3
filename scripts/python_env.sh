# Sourced by check.sh and quickstart.sh: a venv at .venv with the pinned dependencies of
# requirements-test.txt and the `virl` wheel built from this checkout (release, abi3).
# Sets VENV.
ROOT="$(pwd)"
VENV="$ROOT/.venv"
PYTHON="${PYTHON:-python3}"

echo "== python: venv and pinned dependencies"
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --no-cache-dir --disable-pip-version-check -r requirements-test.txt

# build_wheel [PROFILE]: the cargo profile, release by default (check.sh passes ci, the profile
# its cargo tests were built with, so the wheel reuses their compiled dependencies).
build_wheel() {
    local profile="${1:-release}"
    echo "== python: build and install the wheel ($profile)"
    local wheels
    wheels="$(mktemp -d)"
    "$VENV/bin/maturin" build --profile "$profile" --locked --quiet --out "$wheels" --interpreter "$VENV/bin/python"
    "$VENV/bin/python" -m pip install --quiet --no-cache-dir --disable-pip-version-check --force-reinstall --no-deps "$wheels"/virl-*.whl
    rm -rf "$wheels"
}
