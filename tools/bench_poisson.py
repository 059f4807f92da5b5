#!/usr/bin/env python3
"""Screened Poisson benchmark: citytile against Open3D and MeshLab (pymeshlab), side by side.

All three mesh the same oriented points (`cloud.ply` from `gen_city`, normals from citytile's
PCA) at the same depth, one after another, each in its own process under /usr/bin/time. Then
every mesh is measured against the exact surface with Open3D's RaycastingScene:
truth→mesh (exact sample positions, or the cloud itself for real data, to the mesh) and mesh→truth
(area-uniform samples of the mesh inside the data's footprint to the truth; outside it every mesher
only has its apron to the box walls), split by whether the nearest truth is a wall.

    tools/bench_poisson.py DATA_DIR DEPTH [--only citytile,open3d,meshlab] [--trim DENSITY]

Prints a table with wall time, CPU time, peak RSS, faces, distances, and the references' ratios
to citytile (> 1 means citytile is faster / smaller). Use `tools/bench_poisson.sh` to set up
the Python environment and the datasets.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# CITYTILE_BIN runs another build (an A/B comparison of two citytile versions).
CITYTILE = os.environ.get("CITYTILE_BIN", os.path.join(ROOT, "target", "release", "citytile"))

OPEN3D = r"""
import open3d as o3d, sys
pcd = o3d.io.read_point_cloud(sys.argv[1])
mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=int(sys.argv[3]), scale=1.1, linear_fit=False)
o3d.io.write_triangle_mesh(sys.argv[2], mesh)
"""

MESHLAB = r"""
import pymeshlab, sys
ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
ms.generate_surface_reconstruction_screened_poisson(depth=int(sys.argv[3]), pointweight=2.0, samplespernode=1.5, scale=1.1, iters=8, threads=os.cpu_count())
ms.save_current_mesh(sys.argv[2], binary=True, save_vertex_quality=False, save_vertex_normal=False, save_vertex_color=False)
"""


def timed(cmd):
    """Runs cmd under /usr/bin/time; returns (wall s, cpu s, peak RSS bytes)."""
    with tempfile.NamedTemporaryFile("r", suffix=".time") as t:
        r = subprocess.run(["/usr/bin/time", "-f", "%e %U %S %M", "-o", t.name] + cmd,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if r.returncode != 0:
            sys.exit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
        wall, user, sys_, rss = t.read().split()[-4:]
        return float(wall), float(user) + float(sys_), int(rss) * 1024


def distances(mesh_path, exact_path, truth_path):
    import numpy as np
    import open3d as o3d

    def scene_of(m):
        s = o3d.t.geometry.RaycastingScene()
        s.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        return s

    mesh = o3d.io.read_triangle_mesh(mesh_path)
    exact = np.asarray(o3d.io.read_point_cloud(exact_path).points, dtype=np.float32)
    t2m = scene_of(mesh).compute_distance(o3d.core.Tensor(exact)).numpy()
    if not os.path.exists(truth_path):
        # Real data: no exact surface; cloud→mesh only (the paper's C2M).
        return {"faces": len(mesh.triangles), "t2m_mean": float(t2m.mean()), "t2m_p95": float(np.percentile(t2m, 95)),
                "m2t_mean": float("nan"), "m2t_p95": float("nan"), "m2t_wall_share": float("nan"),
                "m2t_wall_mean": float("nan"), "m2t_other_mean": float("nan")}
    truth = o3d.io.read_triangle_mesh(truth_path)
    # Area-uniform samples, not vertices: meshers tessellate differently (PoissonRecon's
    # adaptive extraction puts large triangles where citytile's are uniform).
    n = max(100_000, min(4_000_000, 2 * len(mesh.triangles)))
    verts = np.asarray(mesh.sample_points_uniformly(number_of_points=n).points, dtype=np.float32)
    # Every mesher extends the surface past the data to its box walls (the apron); the truth
    # stops at the data's footprint, so mesh→truth is measured inside the footprint only.
    tv = np.asarray(truth.vertices)
    lo, hi = tv[:, :2].min(0), tv[:, :2].max(0)
    inside = np.all((verts[:, :2] >= lo) & (verts[:, :2] <= hi), axis=1)
    q = verts[inside]
    closest = scene_of(truth).compute_closest_points(o3d.core.Tensor(q))
    m2t = np.linalg.norm(q - closest["points"].numpy(), axis=1)
    # Where the error lies: samples whose nearest truth is a wall (|n_z| < 0.3) or not.
    truth.compute_triangle_normals()
    wall = np.abs(np.asarray(truth.triangle_normals)[closest["primitive_ids"].numpy(), 2]) < 0.3
    return {
        "faces": len(mesh.triangles),
        "t2m_mean": float(t2m.mean()), "t2m_p95": float(np.percentile(t2m, 95)),
        "m2t_mean": float(m2t.mean()), "m2t_p95": float(np.percentile(m2t, 95)),
        "m2t_wall_share": float(wall.mean()),
        "m2t_wall_mean": float(m2t[wall].mean()) if wall.any() else float("nan"),
        "m2t_other_mean": float(m2t[~wall].mean()) if (~wall).any() else float("nan"),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("depth", type=int)
    ap.add_argument("--only", default="citytile,open3d,meshlab")
    ap.add_argument("--trim", type=float, default=None, help="also run citytile with --trim")
    ap.add_argument("--simplify", type=float, default=None, help="also run citytile with --simplify-error (m)")
    ap.add_argument("--measure-only", action="store_true", help="re-measure meshes of an earlier run")
    a = ap.parse_args()
    cloud = os.path.join(a.data, "cloud.ply")
    exact = os.path.join(a.data, "exact.ply")
    truth = os.path.join(a.data, "truth.ply")
    out = os.path.join(a.data, "out")
    os.makedirs(out, exist_ok=True)
    py = sys.executable
    runs = {
        "citytile": [CITYTILE, "reconstruct", "-q", "--in", cloud, "--out", None, "--depth", str(a.depth)],
        "open3d": [py, "-c", OPEN3D, cloud, None, str(a.depth)],
        "meshlab": [py, "-c", "import os\n" + MESHLAB, cloud, None, str(a.depth)],
    }
    if a.trim is not None:
        runs["citytile-trim"] = runs["citytile"] + ["--trim", str(a.trim), "--min-island", "500"]
    if a.simplify is not None:
        runs["citytile-simplified"] = runs["citytile"] + ["--simplify-error", str(a.simplify)]
    rows = {}
    for name in [n for n in runs if n.split("-")[0] in a.only.split(",")]:
        cmd = list(runs[name])
        path = os.path.join(out, f"{name}_d{a.depth}.ply")
        cmd[cmd.index(None)] = path
        if a.measure_only:
            if not os.path.exists(path):
                continue
            wall, cpu, rss = float("nan"), float("nan"), 0
        else:
            wall, cpu, rss = timed(cmd)
        rows[name] = {"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss / 2**20, **distances(path, exact, truth)}
        print(name, json.dumps(rows[name]), flush=True)
    print()
    print(f"{'depth ' + str(a.depth):<14} {'wall s':>8} {'CPU s':>8} {'RSS MB':>8} {'faces':>9} {'t→m mean':>9} {'t→m p95':>8} {'m→t mean':>9} {'m→t p95':>8} {'walls: share':>12} {'m→t':>7} {'rest m→t':>9}")
    for n, r in rows.items():
        print(f"{n:<14} {r['wall_s']:8.1f} {r['cpu_s']:8.1f} {r['peak_rss_mb']:8.0f} {r['faces']:9d} {r['t2m_mean']:9.4f} {r['t2m_p95']:8.4f} {r['m2t_mean']:9.4f} {r['m2t_p95']:8.4f} {r['m2t_wall_share']:12.3f} {r['m2t_wall_mean']:7.4f} {r['m2t_other_mean']:9.4f}")
    if "citytile" in rows:
        c = rows["citytile"]
        for n, r in rows.items():
            if n.startswith("citytile"):
                continue
            print(f"{n} / citytile: wall {r['wall_s'] / c['wall_s']:.2f}×, CPU {r['cpu_s'] / c['cpu_s']:.2f}×, peak RSS {r['peak_rss_mb'] / c['peak_rss_mb']:.2f}×")


if __name__ == "__main__":
    main()
