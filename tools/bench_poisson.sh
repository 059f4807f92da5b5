#!/usr/bin/env bash
# Screened Poisson benchmark, citytile against the references a user would pick instead
# (Open3D's and MeshLab's screened Poisson, both Kazhdan's PoissonRecon code), in one run:
# installs them (pip, in tools/data/venv; Debian's libusb for Open3D), builds citytile, writes the
# synthetic cities (1M, 4M, 16M points) and oriented real fixtures, then runs tools/bench_poisson.py.
#
#   bash tools/bench_poisson.sh            # everything (about 40 minutes on 2 cores)
#   bash tools/bench_poisson.sh quick      # 1M points at depth 10 only
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
if ! ldconfig -p | grep -q libusb-1.0; then
    sudo_() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }
    sudo_ apt-get install -y -q libusb-1.0-0
fi
VENV=tools/data/venv
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/pip" install -q open3d pymeshlab numpy
PY="$VENV/bin/python"
cargo build --release --bin citytile
cargo build --release -p citytile-tools --bin gen_city --bin orient_cloud
D=tools/data
[ -f $D/city_1m/cloud.ply ] || ./target/release/gen_city $D/city_1m 500 4
"$PY" tools/bench_poisson.py $D/city_1m 10 --trim 1.0 --simplify 0.035
[ "${1:-}" = quick ] && exit 0
[ -f $D/city_4m/cloud.ply ] || ./target/release/gen_city $D/city_4m 1000 4
[ -f $D/city_16m/cloud.ply ] || ./target/release/gen_city $D/city_16m 2000 4
./target/release/orient_cloud fixtures/montpellier/data/test_data_77055_627755_LA93_IGN69.laz $D/montpellier_77055
./target/release/orient_cloud fixtures/autzen/autzen_trim.laz $D/autzen
"$PY" tools/bench_poisson.py $D/city_1m 11 --only citytile,open3d
# MeshLab needs about 6 GB per million points: 4M does not fit next to the others in 24 GiB.
"$PY" tools/bench_poisson.py $D/city_4m 11 --only citytile,open3d --trim 1.0
"$PY" tools/bench_poisson.py $D/montpellier_77055 9
"$PY" tools/bench_poisson.py $D/autzen 9
# Linear growth: 16M points at the same cell size (the references would need 30+ GB).
"$PY" tools/bench_poisson.py $D/city_16m 12 --only citytile
