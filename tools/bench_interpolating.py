#!/usr/bin/env python3
"""Ball pivoting against the references (Open3D's and MeshLab's), and citytile's greedy
projection, side by side on the same oriented points.

All mesh `cloud.ply` (points with normals: `gen_city` or `orient_cloud` output) with the same
ball radii (1.5, 3 and 6 × the mean nearest-neighbour distance, as citytile's default), one after
another, each in its own process under /usr/bin/time; MeshLab runs its filter once per radius,
largest last, as its manual suggests for several radii. Every mesh is then measured like
`tools/bench_poisson.py` does (Open3D's RaycastingScene): truth→mesh from the exact sample
positions (or the cloud for real data) and mesh→truth where an exact surface exists, plus holes
through citytile's `eval` (boundary loops off the outer box) and non-manifold edges.

    tools/bench_interpolating.py DATA_DIR

Set up with `tools/bench_poisson.sh quick` (the Python environment and tools/data/city_1m) or
use any DATA_DIR it prepares. PCL (the greedy projection reference) is not installed here: its
Debian package pulls in VTK and Qt, so greedy runs alone.
"""
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_poisson import CITYTILE, distances, timed  # noqa: E402

OPEN3D = r"""
import open3d as o3d, sys
pcd = o3d.io.read_point_cloud(sys.argv[1])
radii = [float(r) for r in sys.argv[3].split(",")]
mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pcd, o3d.utility.DoubleVector(radii))
o3d.io.write_triangle_mesh(sys.argv[2], mesh)
"""

MESHLAB = r"""
import pymeshlab, sys
ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
value = getattr(pymeshlab, "AbsoluteValue", None) or getattr(pymeshlab, "PureValue")
for r in [float(r) for r in sys.argv[3].split(",")]:
    ms.generate_surface_reconstruction_ball_pivoting(ballradius=value(r), clustering=20, creasethr=90)
ms.save_current_mesh(sys.argv[2], binary=True, save_vertex_normal=False, save_vertex_color=False)
"""


def spacing(cloud):
    import numpy as np
    import open3d as o3d
    pcd = o3d.io.read_point_cloud(cloud)
    d = np.asarray(pcd.compute_nearest_neighbor_distance())
    return float(d[d > 0].mean())


def topology(mesh_path, cloud):
    out = subprocess.run([CITYTILE, "--json", "eval", "--mesh", mesh_path, "--cloud", cloud],
                         capture_output=True, text=True, check=True).stdout
    r = json.loads(out)
    return {"holes": r["holes"], "boundary_edges": r["boundary_edges"],
            "non_manifold_edges": r["non_manifold_edges"], "c2m_mean": r["c2m_mean"]}


def main():
    data = sys.argv[1]
    cloud = os.path.join(data, "cloud.ply")
    exact = os.path.join(data, "exact.ply")
    truth = os.path.join(data, "truth.ply")
    out = os.path.join(data, "out")
    os.makedirs(out, exist_ok=True)
    d = spacing(cloud)
    radii = ",".join(f"{k * d:.6f}" for k in (1.5, 3.0, 6.0))
    print(f"mean spacing {d:.4f} m, radii {radii}", flush=True)
    py = sys.executable
    runs = {
        "citytile-bpa": [CITYTILE, "reconstruct", "-q", "--in", cloud, "--out", None,
                         "--algorithm", "ball-pivoting", "--radii", radii],
        "open3d-bpa": [py, "-c", OPEN3D, cloud, None, radii],
        "meshlab-bpa": [py, "-c", MESHLAB, cloud, None, radii],
        "citytile-greedy": [CITYTILE, "reconstruct", "-q", "--in", cloud, "--out", None,
                            "--algorithm", "greedy"],
    }
    rows = {}
    for name, cmd in runs.items():
        cmd = list(cmd)
        path = os.path.join(out, f"{name}.ply")
        cmd[cmd.index(None)] = path
        wall, cpu, rss = timed(cmd)
        rows[name] = {"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss / 2**20,
                      **distances(path, exact, truth), **topology(path, cloud)}
        print(name, json.dumps(rows[name]), flush=True)
    print()
    print(f"{'':<16} {'wall s':>8} {'CPU s':>8} {'RSS MB':>8} {'faces':>9} {'t→m mean':>9} {'t→m p95':>8} "
          f"{'m→t mean':>9} {'m→t p95':>8} {'holes':>7} {'n-m':>5}")
    for n, r in rows.items():
        print(f"{n:<16} {r['wall_s']:8.1f} {r['cpu_s']:8.1f} {r['peak_rss_mb']:8.0f} {r['faces']:9d} "
              f"{r['t2m_mean']:9.4f} {r['t2m_p95']:8.4f} {r['m2t_mean']:9.4f} {r['m2t_p95']:8.4f} "
              f"{r['holes']:7d} {r['non_manifold_edges']:5d}")
    c = rows["citytile-bpa"]
    for n in ("open3d-bpa", "meshlab-bpa"):
        r = rows[n]
        print(f"{n} / citytile-bpa: wall {r['wall_s'] / c['wall_s']:.2f}×, CPU {r['cpu_s'] / c['cpu_s']:.2f}×, "
              f"peak RSS {r['peak_rss_mb'] / c['peak_rss_mb']:.2f}×, faces {r['faces'] / c['faces']:.2f}×")


if __name__ == "__main__":
    main()
