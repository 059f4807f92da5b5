#!/usr/bin/env bash
# Sets up a fresh machine, builds citytile and runs `citytile build` on the bundled example
# (six IGN LiDAR HD tiles of Montpellier). The first build compiles PROJ: a few minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
cargo build --release --bin citytile
./target/release/citytile build fixtures/montpellier/region.toml "$@"
