#!/usr/bin/env bash
# Builds and installs the fidnet Python package into python/.venv (pip + maturin, as a user would with
# `pip install ./python`), then runs its tests: the API against the CLI (CPU and a GPU adapter —
# lavapipe on CPU-only machines), then the Ray tests inside a network namespace that has only `lo`
# (Ray binds to the primary address by default; these tests may only talk to 127.0.0.0/8).
# Non-interactive; as root on Debian 12. Environment: PYTHON (default python3), FIDNET_PY_VENV (default
# python/.venv), CARGO_TARGET_DIR (shared with the CLI build when set), FIDNET_REQUIRE_GPU=1 (fail
# instead of skipping the GPU test when there is no adapter), FIDNET_REQUIRE_PYTHON=1 (a missing test
# dependency such as Hypothesis, pinned below, fails instead of skipping).
set -euo pipefail
cd "$(dirname "$0")"
PY_DIR=$(pwd)
REPO=$(cd .. && pwd)
PYTHON=${PYTHON:-python3}
VENV=${FIDNET_PY_VENV:-$PY_DIR/.venv}
export DEBIAN_FRONTEND=noninteractive PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1
start=$(date +%s)
step() { echo "== $* ($(( $(date +%s) - start )) s)"; }

step "venv $VENV"
if [ ! -x "$VENV/bin/python" ]; then
    if ! "$PYTHON" -m venv "$VENV" >/dev/null 2>&1; then
        # Debian ships ensurepip separately (python3-venv).
        rm -rf "$VENV"
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
        fi
        "$PYTHON" -m venv "$VENV"
    fi
fi
PIP=("$VENV/bin/python" -m pip)
export PATH="$VENV/bin:$PATH"   # the maturin build backend runs `maturin` from PATH
"${PIP[@]}" install -q "maturin>=1.7,<2" "numpy>=1.21" "pytest>=7" "hypothesis==6.170.15" "ray[data]>=2.9" </dev/null

step "fidnet CLI (cargo build --release)"
(cd "$REPO" && cargo build --release --bin fidnet -q)

step "pip install ./python"
rm -f "$PY_DIR"/fidnet/_fidnet*.so   # a stale `maturin develop` build would shadow the wheel
"${PIP[@]}" install -q --no-build-isolation --no-deps --force-reinstall "$PY_DIR" </dev/null

cd "$REPO"
# The pytest script, not `python -m pytest`: the working directory must not come first on sys.path.
PYTEST=("$VENV/bin/pytest" -q -p no:cacheprovider -rsP)

step "pytest python/tests/test_api.py test_hostile.py test_properties.py"
"${PYTEST[@]}" python/tests/test_api.py python/tests/test_hostile.py python/tests/test_properties.py

step "pytest python/tests/test_ray.py (network namespace with only lo)"
if ! command -v ip >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && apt-get install -y -qq iproute2 >/dev/null
fi
ns=(unshare -n)
[ "$(id -u)" = 0 ] || ns=(unshare -rn)
# -s: the tests' figures as they come (-rP would also dump Ray Data's captured debug logs).
FIDNET_REQUIRE_RAY=1 "${ns[@]}" sh -c 'ip link set lo up && exec "$@"' sh \
    "$VENV/bin/pytest" -q -p no:cacheprovider -rs -s python/tests/test_ray.py

step "python tests passed"
