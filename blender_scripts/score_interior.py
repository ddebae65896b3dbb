"""Score how much of each model's surface lies inside its outer shell -- runs inside Blender's Python ONLY.

Two ways to run the same file (it imports nothing from the project; it talks JSON files):

    python score_interior.py --job JOB.json --out RESULTS.jsonl          # bpy installed as a module
    blender -b --factory-startup --python score_interior.py -- --job JOB.json --out RESULTS.jsonl

JOB.json::

    {"models": [{"id": "...", "path": ".../model_normalized.obj"}, ...],
     "params": {"n_points": 10000, "seed": 0, "directions": 6, "min_hit_fraction": 1.0,
                "eps": 1e-4, "min_cavity": 0.04, "points_dir": null, "fault_injection": null}}

For every model, in order, the script appends to RESULTS.jsonl (flushed + fsynced, so a crash loses nothing
finished) first ``{"event": "start", "id": ...}`` and then one result row::

    {"event": "result", "id", "n_points", "n_interior", "interior_ratio", "faces", "parts",
     "bbox": [[xmin, ymin, zmin], [xmax, ymax, zmax]], "seconds", "cpu_seconds", "blender_version",
     "backend": "blender",
     "error": null | "reason"}

The "start" line lets the parent (curation/blender.py) name the culprit when Blender crashes or hangs.

Method. The OBJ is imported with ``bpy.ops.wm.obj_import`` without axis conversion (so coordinates are the
file's own), all mesh objects are joined into one triangle list (world transforms applied), N points are
sampled area-weighted with a seeded numpy generator, and a point is *interior* when at least
``ceil(min_hit_fraction * D)`` of the D rays cast from it (D = 6 axis directions, or 14 / 26 with the cube
diagonals / edge diagonals) hit geometry, and the mean distance to those hits is at least
``min_cavity * bbox_diagonal`` (0 disables it; it keeps small enclosed pockets such as a rim inside a tyre
from counting as interior). A ray starting exactly on the surface would hit its own face, so
the ray origin is moved ``eps * bbox_diagonal`` along the ray direction (not along the normal: that needs no
normals and is what the open3d backend does too, so both backends classify a given point the same way).

``params.points_dir``: when set, the sample points (N, 3) float32, per-point hit counts, summed hit distances
and interior flags
are also written to ``points_dir/<id>.npz`` (the backend-agreement test scores the same points with open3d).
``params.fault_injection``: ``{"crash": [ids], "hang": [ids]}`` -- test-only hooks that make the process die
(os._exit) or sleep forever on those ids, to exercise the parent's crash/timeout recovery.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

# bpy / mathutils are imported inside the functions that need them, so that the pure-numpy helpers
# (direction_set, required_hits, sample_surface) can be imported by curation/interior_open3d.py without
# Blender: both backends then share one sampler and one definition of the direction sets.


# ----------------------------------------------------------------------------- directions
def direction_set(count):
    """Unit ray directions (count, 3): 6 = +-axes, 14 = + 8 cube corners, 26 = + 12 cube edge midpoints."""
    axes = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    corners = [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)]
    edges = [v for v in ((a, b, c) for a in (1, 0, -1) for b in (1, 0, -1) for c in (1, 0, -1))
             if sum(1 for t in v if t != 0) == 2]
    sets = {6: axes, 14: axes + corners, 26: axes + corners + edges}
    if count not in sets:
        raise ValueError(f"directions must be 6, 14 or 26, got {count}")
    dirs = np.asarray(sets[count], dtype=np.float64)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def required_hits(n_directions, min_hit_fraction):
    """Smallest number of hitting rays that makes a point interior."""
    return max(1, min(n_directions, int(math.ceil(min_hit_fraction * n_directions - 1e-9))))


def is_interior(hits, dist_sum, need, min_cavity):
    """Interior flags (N,) bool: enough rays hit AND the mean hit distance (the size of the enclosing
    cavity, in mesh units) is at least ``min_cavity``; that second test keeps small enclosed pockets
    (a rim inside a tyre, a wheel arch) from counting as cabin interior."""
    mean_dist = dist_sum / np.maximum(hits, 1)
    return (hits >= need) & (mean_dist >= min_cavity)


# ----------------------------------------------------------------------------- scene handling
def clear_scene():
    """Remove every object and the data blocks they leave behind (faster than read_factory_settings)."""
    import bpy

    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for collection in (bpy.data.meshes, bpy.data.materials, bpy.data.images, bpy.data.textures,
                       bpy.data.curves):
        for block in list(collection):
            collection.remove(block)


def import_triangles(path):
    """Import an OBJ and join its mesh objects -> (vertices (V, 3) float64, triangles (F, 3) int64, parts)."""
    import bpy

    before = set(bpy.data.objects)
    # No axis conversion: keep the file's coordinates (the open3d backend and the manifest use them).
    result = bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z", validate_meshes=True)
    if "FINISHED" not in result:
        raise RuntimeError(f"obj_import returned {sorted(result)}")
    objects = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    vert_chunks, tri_chunks, offset = [], [], 0
    for obj in objects:
        mesh = obj.data
        mesh.calc_loop_triangles()
        n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
        if n_v == 0 or n_t == 0:
            continue
        co = np.empty(n_v * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3).astype(np.float64)
        m = np.array(obj.matrix_world, dtype=np.float64)
        co = co @ m[:3, :3].T + m[:3, 3]
        tris = np.empty(n_t * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", tris)
        vert_chunks.append(co)
        tri_chunks.append(tris.reshape(-1, 3).astype(np.int64) + offset)
        offset += n_v
    if not tri_chunks:
        raise RuntimeError("no triangles imported (empty or unreadable OBJ)")
    return np.concatenate(vert_chunks), np.concatenate(tri_chunks), len(objects)


# ----------------------------------------------------------------------------- scoring
def sample_surface(vertices, triangles, n_points, seed):
    """Area-weighted uniform surface samples, seeded -> (points (n_points, 3), face normals (n_points, 3))."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    areas = 0.5 * np.linalg.norm(cross, axis=1)
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        raise RuntimeError("zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(n_points), side="right"), len(areas) - 1)
    u, v = rng.random(n_points), rng.random(n_points)
    flip = u + v > 1.0  # fold the unit square onto the triangle
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    points = a[face] + u[:, None] * (b[face] - a[face]) + v[:, None] * (c[face] - a[face])
    normals = cross[face] / np.maximum(2.0 * areas[face], 1e-30)[:, None]
    return points, normals


def count_hits(tree, points, normals, directions, eps, need):
    """Per-point ray hits (N,) int32 and summed hit distances (N,) float64, with early exit.

    Every point casts first along the directions closest to its face normal (both signs: ShapeNet normals
    are not reliably oriented), because an outer-hull point's outward ray is the one that misses. A point
    leaves the candidate set as soon as it can no longer reach ``need`` hits, so hull points cost ~2 rays
    instead of D. Counts are exact for points that stayed candidates to the end and lower bounds otherwise
    (enough to decide interior = hits >= need). ``normals`` may be None (fixed direction order).
    """
    from mathutils import Vector

    n_points, n_dirs = len(points), len(directions)
    hits = np.zeros(n_points, dtype=np.int32)
    dist_sum = np.zeros(n_points, dtype=np.float64)
    misses = np.zeros(n_points, dtype=np.int32)
    allowed_misses = n_dirs - need
    if normals is None:
        order = np.broadcast_to(np.arange(n_dirs), (n_points, n_dirs))
    else:
        order = np.argsort(-np.abs(normals @ directions.T), axis=1, kind="stable")
    alive = np.arange(n_points)
    ray_cast = tree.ray_cast
    for step in range(n_dirs):
        if len(alive) == 0:
            break
        step_dirs = order[alive, step]
        for k in np.unique(step_dirs):
            idx = alive[step_dirs == k]
            d = directions[k]
            dv = Vector(d)
            origins = (points[idx] + eps * d).tolist()
            # ray_cast -> (location, normal, index, distance); a miss gives distance None -> nan.
            dist = np.fromiter(((ray_cast(o, dv)[3] or np.nan) for o in origins), dtype=np.float64,
                               count=len(idx))
            hit = np.isfinite(dist)
            hits[idx[hit]] += 1
            dist_sum[idx[hit]] += dist[hit]
            misses[idx[~hit]] += 1
        alive = alive[misses[alive] <= allowed_misses]
    return hits, dist_sum


def score_model(model, params, directions, version):
    from mathutils.bvhtree import BVHTree

    t0, c0 = time.perf_counter(), time.process_time()
    row = {"event": "result", "id": model["id"], "backend": "blender", "blender_version": version,
           "n_points": 0, "n_interior": 0, "interior_ratio": None, "faces": None, "parts": None,
           "bbox": None, "seconds": None, "error": None}
    try:
        clear_scene()
        vertices, triangles, parts = import_triangles(model["path"])
        if not np.all(np.isfinite(vertices)):
            raise RuntimeError("NaN or infinite vertex coordinates")
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        diag = float(np.linalg.norm(hi - lo))
        n_points = int(params.get("n_points", 10000))
        points, normals = sample_surface(vertices, triangles, n_points, int(params.get("seed", 0)))
        tree = BVHTree.FromPolygons(vertices.tolist(), triangles.tolist(), all_triangles=True, epsilon=0.0)
        need = required_hits(len(directions), float(params.get("min_hit_fraction", 1.0)))
        hits, dist_sum = count_hits(tree, points, normals, directions, float(params.get("eps", 1e-4)) * diag,
                                    need)
        interior = is_interior(hits, dist_sum, need, float(params.get("min_cavity", 0.0)) * diag)
        n_interior = int(interior.sum())
        row.update(n_points=n_points, n_interior=n_interior, interior_ratio=n_interior / n_points,
                   faces=int(len(triangles)), parts=int(parts), bbox=[lo.tolist(), hi.tolist()])
        if params.get("points_dir"):
            os.makedirs(params["points_dir"], exist_ok=True)
            np.savez(os.path.join(params["points_dir"], model["id"] + ".npz"),
                     points=points.astype(np.float32), hits=hits, dist_sum=dist_sum, interior=interior)
    except Exception as exc:  # one bad model must not stop the batch
        row["error"] = f"{model['path']}: blender: {type(exc).__name__}: {str(exc).strip()}"
    row["seconds"] = round(time.perf_counter() - t0, 4)
    row["cpu_seconds"] = round(time.process_time() - c0, 4)  # wall time misleads on a shared machine
    return row


def append_line(fh, obj):
    fh.write(json.dumps(obj) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", required=True, help="job JSON (models + params)")
    parser.add_argument("--out", required=True, help="results JSONL, appended to")
    args = parser.parse_args(argv)
    import bpy

    with open(args.job) as fh:
        job = json.load(fh)
    params = job.get("params", {})
    directions = direction_set(int(params.get("directions", 6)))
    faults = params.get("fault_injection") or {}
    version = bpy.app.version_string
    with open(args.out, "a") as out:
        for model in job["models"]:
            append_line(out, {"event": "start", "id": model["id"]})
            if model["id"] in faults.get("crash", ()):
                os._exit(3)
            if model["id"] in faults.get("hang", ()):
                time.sleep(1e6)
            append_line(out, score_model(model, params, directions, version))
    clear_scene()


if __name__ == "__main__":
    # Under `blender -b --python SCRIPT -- ARGS` our arguments follow "--"; as a plain script they don't.
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    main(argv)
