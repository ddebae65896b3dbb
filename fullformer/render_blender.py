"""Figures with Blender (Cycles on the CPU, headless): point clouds as small spheres, meshes shaded smooth, soft
sun light with a ground shadow, a fixed camera rig, and the cut-away view that shows the cabin.

:func:`render_views` is what callers use (``fullformer render``, the demo report): it renders with Blender
when it is installed and falls back to the matplotlib previews of :mod:`fullformer.render` when Blender is
missing or fails (the reason is logged and returned). :func:`render_previews` does the same for many shapes
with ONE Blender start (:func:`render_blender_batch`): ``fullformer sample``'s previews. The engines are
defined here once (:data:`RENDER_ENGINES`, :data:`PREVIEW_ENGINES`); ``FULLFORMER_BLENDER`` (see
:func:`find_blender`) switches Blender off or picks the binary.

How it runs: the geometry is brought to the toolkit frame (its own bbox centred, longest side 1: every
figure is framed the same), written to a temporary ``.npz``, and ``blender_scripts/render.py`` renders one PNG
per view in a child process (the bpy module in this interpreter, or a ``blender`` binary on PATH), under a
timeout. The views are tiled left to right into the output PNG (written atomically), each with its caption
(:func:`view_label`: "iso view", "cut-away (x > mid removed)", ...).

Views: ``iso`` (3/4 front view from above), ``front``, ``side``, ``top``, ``back``, and ``cutaway``: the half
of the shape on the near side of the mid-plane across its shorter horizontal axis is removed
(:func:`fullformer.render.cutaway_points` for clouds; an exact plane cut for meshes) and the camera looks at
the cut face from the removed side, slightly from above.
"""
from __future__ import annotations

import importlib.util
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

RENDER_SCRIPT = Path(__file__).resolve().parent.parent / "blender_scripts" / "render.py"
BLENDER_VIEWS = ("iso", "front", "side", "top", "back", "cutaway")
DEFAULT_RESOLUTION = (1024, 768)
DEFAULT_SAMPLES = 4
DEFAULT_POINT_RADIUS = None  # auto: see auto_point_radius


def auto_point_radius(n_points: int) -> float:
    """Sphere radius (frame units) that closes a car-like surface of N points without blobbing it: 0.0035 at
    100k points, scaled with the mean spacing (1 / sqrt(N)), kept in [0.0015, 0.02]."""
    return float(np.clip(0.0035 * np.sqrt(100_000 / max(n_points, 1)), 0.0015, 0.02))


class BlenderNotFound(RuntimeError):
    """Neither the bpy module nor a ``blender`` binary is available."""


BLENDER_ENV = "FULLFORMER_BLENDER"


def find_blender(prefer: str = "auto") -> tuple[str, str | None]:
    """How to run Blender here: ("module", None) for the bpy module in ``sys.executable`` (run as a child
    process, never imported here), or ("binary", path) for a ``blender`` executable on PATH. ``prefer`` is
    auto | module | binary.

    The environment variable ``FULLFORMER_BLENDER`` overrides the search: ``none`` (or ``off``, ``0``, empty)
    means no Blender (every ``auto`` render falls back to matplotlib), ``module`` only the bpy module, and
    any other value is the path of the ``blender`` executable to use."""
    env = os.environ.get(BLENDER_ENV)
    if env is not None:
        env = env.strip()
        if env.lower() in ("", "none", "off", "0", "false"):
            raise BlenderNotFound(f"Blender switched off ({BLENDER_ENV}={env!r})")
        if env.lower() != "module":
            binary = shutil.which(env)
            if binary is None or prefer == "module":
                raise BlenderNotFound(f"{BLENDER_ENV}={env!r} is not an executable (prefer={prefer!r})")
            return "binary", binary
        prefer = "module"
    has_module = importlib.util.find_spec("bpy") is not None
    binary = shutil.which("blender")
    if prefer in ("auto", "module") and has_module:
        return "module", None
    if prefer in ("auto", "binary") and binary:
        return "binary", binary
    raise BlenderNotFound(
        f"no Blender found (prefer={prefer!r}): install the bpy module (pip install bpy==5.0.1) or put a "
        "`blender` executable on PATH, or use the open3d backend (--backend open3d)")


def blender_available(prefer: str = "auto") -> bool:
    """Whether :func:`find_blender` finds a way to run Blender (nothing is started)."""
    try:
        find_blender(prefer)
    except BlenderNotFound:
        return False
    return True


def blender_command(script: Path, script_args: list[str], prefer: str = "auto") -> list[str]:
    """The command line that runs ``script`` inside Blender's Python with ``script_args``."""
    kind, binary = find_blender(prefer)
    if kind == "module":
        return [sys.executable, str(script), *script_args]
    return [binary, "-b", "--factory-startup", "--python", str(script), "--", *script_args]


# --- geometry --------------------------------------------------------------------------------------------

def load_geometry(path) -> dict:
    """A cloud or mesh file -> {"points": (N, 3)} or {"vertices": (V, 3), "faces": (F, 3)}, coordinates as
    stored. Clouds: :func:`fullformer.cloudio.is_cloud_file`; anything else goes to the mesh loader."""
    from .cloudio import is_cloud_file, load_cloud
    from .meshio import load_mesh

    if is_cloud_file(path):
        return {"points": load_cloud(path)}
    mesh = load_mesh(path)
    return {"vertices": np.asarray(mesh.vertices, np.float64), "faces": np.asarray(mesh.faces, np.int64)}


def _to_frame(geometry: dict) -> dict:
    from .frame import frame_transform_for

    key = "points" if "points" in geometry else "vertices"
    t = frame_transform_for(geometry[key])
    out = dict(geometry)
    out[key] = t.to_frame(geometry[key]).astype(np.float32)
    return out


def _cut_axis(points: np.ndarray) -> tuple[int, float]:
    """(axis across the shape, its mid value): the shorter horizontal axis, as fullformer.render cuts."""
    extent = points.max(axis=0) - points.min(axis=0)
    axis = 0 if extent[0] <= extent[2] else 2
    return axis, float(0.5 * (points[:, axis].max() + points[:, axis].min()))


def cutaway_geometry(geometry: dict) -> tuple[dict, list[float]]:
    """Remove the half on the + side of the mid-plane across the shorter horizontal axis.

    Returns (cut geometry, camera direction in the toolkit frame: from the removed side, from above)."""
    from .render import cutaway_points

    if "points" in geometry:
        kept, _, _ = cutaway_points(geometry["points"])
        axis, _ = _cut_axis(geometry["points"])
        cut = {"points": kept}
    else:
        from trimesh.intersections import slice_faces_plane

        v = geometry["vertices"]
        axis, mid = _cut_axis(v)
        normal = np.zeros(3)
        normal[axis] = -1.0  # keep the side with axis <= mid (the same half as cutaway_points)
        origin = np.zeros(3)
        origin[axis] = mid
        # Triangles crossing the plane are clipped exactly; the cut stays open (no cap), so the cabin shows.
        verts, faces = slice_faces_plane(np.asarray(v, np.float64), np.asarray(geometry["faces"]),
                                         plane_normal=normal, plane_origin=origin)[:2]
        cut = {"vertices": np.asarray(verts, np.float32), "faces": np.asarray(faces, np.int64)}
    direction = [0.0, 0.45, 0.0]
    direction[axis] = 1.0
    other = 2 if axis == 0 else 0
    direction[other] = 0.35  # a little off-axis so seats read as volumes, not outlines
    return cut, direction


def view_label(view: str, geometry: dict) -> str:
    """The caption of a view's tile: its name; the cut-away says which half was removed (the same words as
    the matplotlib previews, :func:`fullformer.render.cutaway_mask`)."""
    if view != "cutaway":
        return f"{view} view"
    pts = geometry["points"] if "points" in geometry else geometry["vertices"]
    axis, _ = _cut_axis(np.asarray(pts))
    return f"cut-away ({'xyz'[axis]} > mid removed)"


def label_tile(image, text: str):
    """``image`` (PIL RGB) with ``text`` in a light band across its top-left corner: every tiled view says
    which one it is (a cut-away of a hull-only car looks like a plain side view otherwise)."""
    from PIL import ImageDraw, ImageFont

    w, h = image.size
    draw = ImageDraw.Draw(image)
    size = max(8, h // 22)
    while True:  # the largest font up to h / 22 whose caption fits the tile's width
        try:
            font = ImageFont.load_default(size=size)
        except (TypeError, OSError):  # a Pillow without FreeType: the fixed bitmap font
            font = ImageFont.load_default()
        left, top, right, bottom = draw.textbbox((0, 0), text, font=font)
        pad = max(2, size // 3)
        if right - left + 2 * pad <= w or size <= 8:
            break
        size -= 1
    draw.rectangle((0, 0, min(w, right - left + 2 * pad), bottom - top + 2 * pad), fill=(255, 255, 255))
    draw.text((pad - left, pad - top), text, fill=(30, 30, 30), font=font)
    return image


def _save_geometry(path: Path, geometry: dict) -> None:
    np.savez(path, **{k: np.asarray(v) for k, v in geometry.items()})


# --- Blender ---------------------------------------------------------------------------------------------

def _as_geometry(geometry) -> dict:
    if isinstance(geometry, (str, Path)):
        return load_geometry(geometry)
    if not isinstance(geometry, dict):
        return {"points": np.asarray(geometry, dtype=np.float64).reshape(-1, 3)}
    return geometry


def _is_empty(geometry: dict) -> bool:
    return len(geometry["points"]) == 0 if "points" in geometry else len(geometry["faces"]) == 0


def render_blender(geometry, out_png, views=("iso",), resolution=DEFAULT_RESOLUTION, samples: int = DEFAULT_SAMPLES,
                   point_radius: float | None = DEFAULT_POINT_RADIUS, threads: int = 0, timeout_s: float = 600.0,
                   color=(0.85, 0.42, 0.18), prefer: str = "auto") -> dict:
    """Render ``geometry`` (a file path, an (N, 3) array of points, or a geometry dict as
    :func:`load_geometry` returns) with Blender into ``out_png`` (views tiled left to right).

    resolution: (width, height) pixels per view; samples: Cycles samples per pixel (denoised); threads: render
    threads (0 = all cores); point_radius: sphere radius in frame units (None: :func:`auto_point_radius`). Raises BlenderNotFound, or
    RuntimeError with the tail of Blender's log when the child fails or times out.
    Returns {"out_png", "views", "seconds": {"total", "render_per_view"}, "blender_version", "engine", ...}.
    """
    return render_blender_batch([(geometry, out_png)], views=views, resolution=resolution, samples=samples,
                                point_radius=point_radius, threads=threads, timeout_s=timeout_s, color=color,
                                prefer=prefer)[0]


def render_blender_batch(items, views=("iso",), resolution=DEFAULT_RESOLUTION, samples: int = DEFAULT_SAMPLES,
                         point_radius: float | None = DEFAULT_POINT_RADIUS, threads: int = 0,
                         timeout_s: float = 600.0, color=(0.85, 0.42, 0.18), prefer: str = "auto") -> list[dict]:
    """:func:`render_blender` for many shapes in ONE Blender process (one start-up for N pictures).

    items: [(geometry, out_png), ...], geometry as :func:`render_blender` takes it (an empty one raises
    ValueError: nothing to frame). Every shape gets the same ``views``, its own ground plane and (with
    ``point_radius`` None) its own sphere radius. timeout_s: per shape (the child gets ``timeout_s * N``).
    All or nothing: a failing child raises (RuntimeError / BlenderNotFound) and no PNG is written.
    Returns one dict per item, as :func:`render_blender`; "seconds_wall" is the batch's wall time shared
    out evenly, "batch": {"size", "seconds_wall"} the whole batch's.
    """
    from PIL import Image

    from .fileio import atomic_path

    views = tuple(views)
    unknown = [v for v in views if v not in BLENDER_VIEWS]
    if unknown or not views:
        raise ValueError(f"unknown view(s) {unknown}; choose from {BLENDER_VIEWS}")
    items = [(_as_geometry(g), Path(png)) for g, png in items]
    if not items:
        return []
    for g, png in items:
        if _is_empty(g):
            raise ValueError(f"{png.name}: empty geometry, nothing to render")
    t0 = time.perf_counter()
    find_blender(prefer)  # BlenderNotFound before any work
    prepared = []
    with tempfile.TemporaryDirectory(prefix="fullformer-render-") as tmp:
        tmp = Path(tmp)
        job_views = []
        for k, (geometry, out_png) in enumerate(items):
            geometry = _to_frame(geometry)
            is_cloud = "points" in geometry
            n_items = len(geometry["points"]) if is_cloud else len(geometry["faces"])
            radius = auto_point_radius(n_items if is_cloud else 100_000) if point_radius is None else point_radius
            full = tmp / f"shape{k}_full.npz"
            _save_geometry(full, geometry)
            first = len(job_views)
            for i, view in enumerate(views):
                entry = {"name": view, "file": str(tmp / f"shape{k}_view{i}_{view}.png"), "geometry": str(full),
                         "ground": str(full), "point_radius": float(radius), "label": view_label(view, geometry)}
                if view == "cutaway":
                    cut, direction = cutaway_geometry(geometry)
                    _save_geometry(tmp / f"shape{k}_cut.npz", cut)
                    entry.update(geometry=str(tmp / f"shape{k}_cut.npz"), direction=direction)
                job_views.append(entry)
            prepared.append({"out_png": out_png, "views": job_views[first:], "first": first, "radius": radius,
                             "count": ("n_points" if is_cloud else "n_faces", int(n_items))})
        job = {"views": job_views, "resolution": [int(resolution[0]), int(resolution[1])], "samples": int(samples),
               "engine": "cycles", "threads": int(threads), "color": [float(c) for c in color],
               "result": str(tmp / "result.json")}
        (tmp / "job.json").write_text(json.dumps(job))
        cmd = blender_command(RENDER_SCRIPT, ["--job", str(tmp / "job.json")], prefer)
        total_timeout = timeout_s * len(items)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=total_timeout,
                                  stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"Blender render timed out after {total_timeout:g} s") from exc
        result_path = tmp / "result.json"
        if proc.returncode != 0 or not result_path.exists():
            tail = " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-8:])[-800:]
            raise RuntimeError(f"Blender render failed (exit code {proc.returncode}): {tail}")
        result = json.loads(result_path.read_text())
        for p in prepared:
            images = [label_tile(Image.open(v["file"]).convert("RGB"), v["label"]) for v in p["views"]]
            w, h = images[0].size
            sheet = Image.new("RGB", (w * len(images), h), (255, 255, 255))
            for i, im in enumerate(images):
                sheet.paste(im, (i * w, 0))
            with atomic_path(p["out_png"], suffix=".png") as tmp_png:
                sheet.save(tmp_png, format="PNG")
    wall = time.perf_counter() - t0
    per_view = result.get("seconds", {}).get("render_per_view", [])
    out = []
    for p in prepared:
        key, count = p["count"]
        out.append({**{k: v for k, v in result.items() if k not in ("seconds", "views")},
                    "seconds": {"total": result.get("seconds", {}).get("total"),
                                "render_per_view": per_view[p["first"]:p["first"] + len(views)]},
                    "out_png": str(p["out_png"]), "views": list(views), "labels": [v["label"] for v in p["views"]],
                    "resolution": list(resolution),
                    "samples": int(samples), key: count, "point_radius": float(p["radius"]),
                    "renderer": "blender", "seconds_wall": round(wall / len(prepared), 3),
                    "batch": {"size": len(prepared), "seconds_wall": round(wall, 3)}})
    return out


# --- the one entry point ---------------------------------------------------------------------------------

RENDER_ENGINES = ("auto", "blender", "matplotlib")  # `fullformer render --engine`, the demo's figure_engine
PREVIEW_ENGINES = (*RENDER_ENGINES, "none")  # `fullformer sample --preview-engine` (none: no previews)
DEFAULT_ENGINE = "auto"
PREVIEW_VIEWS = ("iso", "cutaway")  # Blender previews; the matplotlib ones keep fullformer.render's views
PREVIEW_RESOLUTION = (640, 480)  # pixels per view of a Blender preview

MATPLOTLIB_VIEWS = {"iso": "iso", "front": "front", "side": "side", "top": "top", "back": "iso",
                    "cutaway": "cutaway"}


def check_engine(engine: str, engines=RENDER_ENGINES) -> str:
    if engine not in engines:
        raise ValueError(f"unknown render engine {engine!r}; choose {', '.join(engines)}")
    return engine


def render_views(geometry, out_png, views=("iso", "cutaway"), engine: str = DEFAULT_ENGINE, title: str | None = None,
                 **blender_kwargs) -> dict:
    """Render ``geometry`` (file path, (N, 3) points, or geometry dict) to ``out_png``.

    engine: "blender", "matplotlib", or "auto" (Blender when available; on any Blender failure it logs the
    reason and falls back to matplotlib). A mesh is drawn by matplotlib as its vertices. Returns a dict with
    "out_png", "renderer" ("blender" | "matplotlib") and, after a fallback, "fallback_reason".
    """
    check_engine(engine)
    geometry = _as_geometry(geometry)
    reason = None
    if engine in ("auto", "blender"):
        try:
            return render_blender(geometry, out_png, views=views, **blender_kwargs)
        except (BlenderNotFound, RuntimeError, OSError) as exc:
            if engine == "blender":
                raise
            reason = f"{type(exc).__name__}: {exc}"
            logger.warning("Blender render failed, falling back to matplotlib: %s", reason)
    from . import render as mpl_render

    t0 = time.perf_counter()
    g = _to_frame(geometry)
    pts = g["points"] if "points" in g else g["vertices"]
    mpl_views = tuple(dict.fromkeys(MATPLOTLIB_VIEWS[v] for v in views))
    mpl_render.render_views(pts, out_png, title=title, views=mpl_views)
    out = {"out_png": str(out_png), "renderer": "matplotlib", "views": list(mpl_views),
           "seconds_wall": round(time.perf_counter() - t0, 3)}
    if reason:
        out["fallback_reason"] = reason
    return out


def render_previews(items, engine: str = DEFAULT_ENGINE, views=PREVIEW_VIEWS, resolution=PREVIEW_RESOLUTION,
                    samples: int = DEFAULT_SAMPLES, threads: int = 0, timeout_s: float = 300.0,
                    prefer: str = "auto") -> list[dict]:
    """Preview PNGs of many shapes with one Blender start (``fullformer sample``'s previews).

    items: [{"geometry": (N, 3) points | geometry dict | file, "out_png": path, "title": str (matplotlib
    only)}, ...]; a mesh is a dict with "vertices" and "faces" (frame units). engine: one of
    :data:`PREVIEW_ENGINES`: "blender" renders all of them in one Blender process (:func:`render_blender_batch`,
    ``views`` at ``resolution`` per view) and raises when it cannot; "auto" does the same when Blender is there
    and falls back to matplotlib for all of them when it is missing or fails; "matplotlib" draws
    :mod:`fullformer.render`'s previews (front / side / top / iso / cut-away; meshes shaded); "none" writes
    nothing. An empty shape (no points or faces) is always drawn by matplotlib (a blank panel says so).
    Returns one dict per item: {"out_png", "renderer": "blender" | "matplotlib" | None, "views", and after a
    fallback "fallback_reason"}.
    """
    check_engine(engine, PREVIEW_ENGINES)
    items = [dict(it, geometry=_as_geometry(it["geometry"])) for it in items]
    results: list[dict | None] = [None] * len(items)
    if engine == "none":
        return [{"out_png": None, "renderer": None} for _ in items]
    reason = None
    if engine in ("auto", "blender"):
        todo = [k for k, it in enumerate(items) if not _is_empty(it["geometry"])]
        try:
            done = render_blender_batch([(items[k]["geometry"], items[k]["out_png"]) for k in todo], views=views,
                                        resolution=resolution, samples=samples, threads=threads,
                                        timeout_s=timeout_s, prefer=prefer)
        except (BlenderNotFound, RuntimeError, OSError) as exc:
            if engine == "blender":
                raise
            reason = f"{type(exc).__name__}: {exc}"
            logger.warning("Blender previews failed, falling back to matplotlib: %s", reason)
        else:
            for k, res in zip(todo, done):
                results[k] = {"out_png": res["out_png"], "renderer": "blender", "views": res["views"],
                              "labels": res["labels"],
                              "resolution": res["resolution"], "seconds_wall": res["seconds_wall"],
                              "batch": res["batch"]}
    for k, it in enumerate(items):
        if results[k] is None:
            why = reason or ("empty shape" if engine != "matplotlib" else None)
            results[k] = _matplotlib_preview(it["geometry"], it["out_png"], it.get("title"), why)
    return results


def _matplotlib_preview(geometry: dict, out_png, title: str | None, reason: str | None) -> dict:
    from . import render as mpl_render

    t0 = time.perf_counter()
    if "faces" in geometry and len(geometry["faces"]):
        import trimesh

        mesh = trimesh.Trimesh(np.asarray(geometry["vertices"]), np.asarray(geometry["faces"]), process=False)
        mpl_render.render_mesh_views(mesh, out_png, title=title)
    else:
        pts = geometry["points"] if "points" in geometry else geometry["vertices"]
        mpl_render.render_views(np.asarray(pts), out_png, title=title)
    out = {"out_png": str(out_png), "renderer": "matplotlib", "views": list(mpl_render.DEFAULT_VIEWS),
           "seconds_wall": round(time.perf_counter() - t0, 3)}
    if reason:
        out["fallback_reason"] = reason
    return out
