#!/usr/bin/env bash
# Sets up a fresh machine and runs the whole test suite (unit, integration and doc tests of
# every crate). Tests read the real LiDAR samples in ../shared/data (or $CITYTILE_SHARED_DATA).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
cargo test --workspace --release "$@"
