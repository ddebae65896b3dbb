"""Render a point cloud or a triangle mesh to PNGs with a fixed camera rig -- runs inside Blender's Python ONLY.

Two ways to run the same file (it imports nothing from the project; it talks JSON files):

    python render.py --job JOB.json                                   # bpy installed as a module
    blender -b --factory-startup --python render.py -- --job JOB.json

JOB.json::

    {"geometry": "GEOM.npz",            # "points" (N, 3) or "vertices" (V, 3) + "faces" (F, 3), toolkit frame
     "views": [{"name": "iso", "file": "iso.png", "geometry": "GEOM.npz"}, ...],  # per view (a cut-away
                                        #   view has its own, already cut, geometry file); optional per view:
                                        #   "ground": GEOM.npz whose lowest point the ground plane touches
                                        #   (default: the first geometry), "point_radius", "direction"
     "resolution": [1024, 768], "samples": 32, "engine": "cycles" | "eevee", "threads": 0,
     "point_radius": 0.004, "result": "RESULT.json"}

Coordinates come in the toolkit frame (y up, shapes in [-0.5, 0.5]^3) and are turned to Blender's z-up frame
here (x, y, z) -> (x, -z, y). Points become a point cloud object (Geometry Nodes "Mesh to Points"), which
Cycles renders natively as spheres, so 100k points cost one BVH build instead of 100k objects; meshes are
shaded smooth. One sun with a soft angle casts a ground shadow on a plane under the shape; a grey world gives
fill light. Several shapes in one job (a batch: one Blender start for many previews) are built once each and
shown one at a time; each view moves the ground plane under its own full shape ("ground"). The camera positions depend only on the view name (fixed rig), so figures compare across runs.
RESULT.json: {"seconds": {"build", "render"}, "blender_version", "engine", "views": [...]}.
"""
import argparse
import json
import math
import sys
import time

import numpy as np

# Camera directions (toolkit frame, from the target towards the camera) and elevation, per view.
# ShapeNet cars face -z (front), so "iso" is the front-left 3/4 view from above.
RIG = {
    "iso": (np.array([-1.0, 0.55, -1.1]), 35.0),
    "front": (np.array([0.0, 0.12, -1.0]), 35.0),
    "side": (np.array([-1.0, 0.12, 0.0]), 35.0),
    "top": (np.array([0.0, 1.0, 0.001]), 35.0),
    "back": (np.array([1.0, 0.55, 1.1]), 35.0),
}
CAMERA_DISTANCE = 2.3  # frame units: the [-0.5, 0.5]^3 box fits at 35 deg lens angle


def to_blender(p):
    """(N, 3) toolkit frame (y up) -> Blender frame (z up)."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)


def clear_scene(bpy):
    bpy.ops.wm.read_factory_settings(use_empty=True)


def make_material(bpy, name, rgb, roughness=0.55):
    mat = bpy.data.materials.new(name)
    if not mat.node_tree:  # Blender < 5 needs node materials switched on
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    return mat


def mesh_object(bpy, name, verts, faces=None):
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", np.ascontiguousarray(verts, dtype=np.float32).ravel())
    if faces is not None and len(faces):
        faces = np.asarray(faces, dtype=np.int32)
        me.loops.add(faces.size)
        me.loops.foreach_set("vertex_index", faces.ravel())
        me.polygons.add(len(faces))
        me.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
        me.polygons.foreach_set("use_smooth", np.ones(len(faces), dtype=bool))
    me.update()
    me.validate(clean_customdata=False)
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def points_modifier(bpy, obj, radius, material):
    """Geometry Nodes: mesh vertices -> point cloud of spheres of ``radius`` with ``material``."""
    ng = bpy.data.node_groups.new("points", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = radius
    set_mat = ng.nodes.new("GeometryNodeSetMaterial")
    set_mat.inputs["Material"].default_value = material
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], set_mat.inputs["Geometry"])
    ng.links.new(set_mat.outputs["Geometry"], gout.inputs[0])
    mod = obj.modifiers.new("points", "NODES")
    mod.node_group = ng


def load_geometry(path):
    with np.load(path) as data:
        if "points" in data.files:
            return to_blender(data["points"]), None
        return to_blender(data["vertices"]), np.asarray(data["faces"], dtype=np.int64)


def setup_scene(bpy, job):
    scene = bpy.context.scene
    engine = job.get("engine", "cycles")
    if engine == "cycles":
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(job.get("samples", 32))
        scene.cycles.use_adaptive_sampling = True
        scene.cycles.adaptive_threshold = 0.05
        # Few samples + the denoiser: on 2 CPU cores the path tracer, not the scene, is the cost.
        scene.cycles.use_denoising = bool(job.get("denoise", True))
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
        # HIGH quality + ACCURATE prefilter cost twice the CPU of BALANCED + FAST here for no visible gain.
        scene.cycles.denoising_quality = job.get("denoise_quality", "BALANCED")
        scene.cycles.denoising_prefilter = "FAST"
        # Few bounces (default 0: direct sun + sky light only): a matte object on a plane needs no more, and
        # each bounce costs a full pass (measured in benchmarks/render.py).
        bounces = int(job.get("bounces", 0))
        scene.cycles.max_bounces = bounces
        scene.cycles.diffuse_bounces = bounces
        scene.cycles.glossy_bounces = 0
        scene.cycles.transmission_bounces = 0
        scene.cycles.transparent_max_bounces = 0
        scene.cycles.use_light_tree = False  # one sun + the world: nothing to choose between
    else:
        scene.render.engine = "BLENDER_EEVEE"
        scene.eevee.taa_render_samples = int(job.get("samples", 32))
    threads = int(job.get("threads", 0))
    if threads > 0:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads
    w, h = job.get("resolution", [1024, 768])
    scene.render.resolution_x, scene.render.resolution_y = int(w), int(h)
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "Standard"  # no filmic wash-out: colours as chosen
    world = bpy.data.worlds.new("world")
    if not world.node_tree:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.92, 0.93, 0.95, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.65
    scene.world = world
    sun_data = bpy.data.lights.new("sun", "SUN")
    sun_data.energy = 3.2
    sun_data.angle = math.radians(12.0)  # soft shadow edge
    sun = bpy.data.objects.new("sun", sun_data)
    sun.rotation_euler = (math.radians(38.0), 0.0, math.radians(-35.0))
    scene.collection.objects.link(sun)
    cam_data = bpy.data.cameras.new("camera")
    cam_data.angle = math.radians(35.0)
    cam = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    return scene, cam


def aim(cam, direction_toolkit, distance, target):
    import mathutils

    d = to_blender(direction_toolkit)[0]
    d = d / np.linalg.norm(d)
    loc = np.asarray(target) + d * distance
    cam.location = mathutils.Vector(loc.tolist())
    look = mathutils.Vector((np.asarray(target) - loc).tolist())
    cam.rotation_euler = look.to_track_quat("-Z", "Y").to_euler()


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", required=True, help="job JSON")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    import bpy

    with open(args.job) as fh:
        job = json.load(fh)
    clear_scene(bpy)
    scene, cam = setup_scene(bpy, job)
    body = make_material(bpy, "body", tuple(job.get("color", (0.85, 0.42, 0.18))))
    ground_mat = make_material(bpy, "ground", (0.9, 0.9, 0.9), roughness=0.9)
    job_radius = float(job.get("point_radius", 0.004))
    built, ground_z, times, outputs = {}, {}, [], []
    ground = mesh_object(bpy, "ground", np.array([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]]),
                         np.array([[0, 1, 2], [0, 2, 3]]))
    ground.data.materials.append(ground_mat)
    first = job["views"][0]["geometry"] if job["views"] else None
    for view in job["views"]:
        for obj in list(scene.collection.objects):
            if obj.get("fullformer_geometry"):
                obj.hide_render = True
        key = view["geometry"]
        radius = float(view.get("point_radius", job_radius))
        if key not in built:
            verts, faces = load_geometry(key)
            obj = mesh_object(bpy, f"shape{len(built)}", verts, faces)
            obj["fullformer_geometry"] = True
            if faces is None:
                points_modifier(bpy, obj, radius, body)
            else:
                obj.data.materials.append(body)
            built[key] = obj
        built[key].hide_render = False
        # The ground plane stays under the *full* shape (not its cut-away), so the views of a shape share it.
        ground_key = view.get("ground", first)
        if ground_key not in ground_z:
            verts, faces = load_geometry(ground_key)
            ground_z[ground_key] = float(verts[:, 2].min()) - (radius if faces is None else 0.0)
        ground.location.z = ground_z[ground_key]
        direction, _ = RIG.get(view.get("rig", view["name"]), RIG["iso"])
        if view.get("direction") is not None:
            direction = np.asarray(view["direction"], dtype=np.float64)
        aim(cam, direction, CAMERA_DISTANCE, target=(0.0, 0.0, 0.0))
        t = time.perf_counter()
        scene.render.filepath = view["file"]
        bpy.ops.render.render(write_still=True)
        times.append(round(time.perf_counter() - t, 3))
        outputs.append(view["file"])
    result = {"seconds": {"total": round(time.perf_counter() - t0, 3), "render_per_view": times},
              "blender_version": bpy.app.version_string, "engine": scene.render.engine, "views": outputs}
    with open(job["result"], "w") as fh:
        json.dump(result, fh)


if __name__ == "__main__":
    # Under `blender -b --python SCRIPT -- ARGS` our arguments follow "--"; as a plain script they don't.
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    main(argv)
