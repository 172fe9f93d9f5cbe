"""Blender (bpy) half of ``make_video_rig.py``: builds an animated room, places a camera rig and renders every
camera's frames as PNGs, with each camera's pose and its visible depth range in ``cameras.json``.

Run by ``make_video_rig.py`` (``blender -b --python this_file -- ARGS``); Blender's own Python has no numpy, so
everything here is plain Python. The scene (a brick back wall, a checkered floor, a monkey head turning, a ball
bouncing, a box sliding, a bar swinging) is a closed-form function of the frame, so a re-render gives the same
images.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import bpy  # type: ignore[import-not-found]
from mathutils import Vector  # type: ignore[import-not-found]


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--arc-degrees", type=float, default=70.0, help="angle spanned by the rig's arc")
    ap.add_argument("--radius", type=float, default=4.5, help="distance of the cameras from the point they look at")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--surfaces", choices=("patterned", "noise"), default="patterned")
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    return ap.parse_args(argv)


def material(name: str, kind: str, colors: tuple[tuple[float, ...], ...], scale: float,
             ramp_range: tuple[float, float] = (0.0, 1.0), detail: float | None = None) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.8
    tex = nodes.new({"brick": "ShaderNodeTexBrick", "checker": "ShaderNodeTexChecker",
                     "wave": "ShaderNodeTexWave", "noise": "ShaderNodeTexNoise"}[kind])
    tex.inputs["Scale"].default_value = scale
    if detail is not None:
        tex.inputs["Detail"].default_value = detail
    if kind in ("brick", "checker"):
        tex.inputs["Color1"].default_value = colors[0]
        tex.inputs["Color2"].default_value = colors[1]
        if kind == "brick":
            tex.inputs["Mortar"].default_value = colors[2]
        links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = colors[0]
        ramp.color_ramp.elements[1].color = colors[1]
        ramp.color_ramp.elements[0].position, ramp.color_ramp.elements[1].position = ramp_range
        links.new(tex.outputs["Fac"], ramp.inputs["Fac"])
        links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def build_scene(frames: int, surfaces: str = "patterned") -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, frames - 1
    # the room: back wall at y = 4.2, floor at z = 0
    bpy.ops.mesh.primitive_plane_add(size=1, location=(0, 4.2, 2.0), rotation=(math.pi / 2, 0, 0))
    wall = bpy.context.object
    wall.scale = (10, 5, 1)
    # "noise": the wall's and the floor's colours as aperiodic noise (its contrast stretched: the noise's values
    # gather around 0.5), so that no depth but the true one matches the views; a periodic texture seen from a few
    # cameras is matched as well at aliased depths
    if surfaces == "patterned":
        wall_mat = material("bricks", "brick", ((0.55, 0.18, 0.1, 1), (0.35, 0.12, 0.08, 1), (0.8, 0.8, 0.75, 1)), 1.2)
        floor_mat = material("floor", "checker", ((0.85, 0.85, 0.8, 1), (0.15, 0.2, 0.3, 1)), 6.0)
    else:
        wall_mat = material("bricks", "noise", ((0.55, 0.18, 0.1, 1), (0.8, 0.8, 0.75, 1)), 12.0, (0.4, 0.6), 8.0)
        floor_mat = material("floor", "noise", ((0.85, 0.85, 0.8, 1), (0.15, 0.2, 0.3, 1)), 12.0, (0.4, 0.6), 8.0)
    wall.data.materials.append(wall_mat)
    bpy.ops.mesh.primitive_plane_add(size=10, location=(0, 1.5, 0))
    bpy.context.object.data.materials.append(floor_mat)
    # a monkey head turning once about its vertical axis
    bpy.ops.mesh.primitive_monkey_add(size=0.9, location=(-0.9, 2.4, 0.7))
    monkey = bpy.context.object
    bpy.ops.object.shade_smooth()
    monkey.data.materials.append(material("monkey", "wave", ((0.9, 0.7, 0.1, 1), (0.1, 0.4, 0.2, 1)), 3.0))
    # a ball bouncing three times
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.28, location=(0.9, 2.0, 0.28))
    ball = bpy.context.object
    bpy.ops.object.shade_smooth()
    ball.data.materials.append(material("ball", "checker", ((0.9, 0.1, 0.1, 1), (0.95, 0.95, 0.95, 1)), 4.0))
    # a box sliding along the wall
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(-1.2, 3.6, 0.25))
    box = bpy.context.object
    box.data.materials.append(material("box", "noise", ((0.1, 0.2, 0.8, 1), (0.7, 0.85, 1.0, 1)), 8.0))
    # a thin bar swinging from above, like a pendulum
    bpy.ops.mesh.primitive_cylinder_add(radius=0.03, depth=1.2, location=(0.2, 2.9, 1.8))
    bar = bpy.context.object
    bar.data.materials.append(material("bar", "noise", ((0.2, 0.2, 0.2, 1), (0.9, 0.9, 0.3, 1)), 20.0))
    for f in range(frames):
        s = f / max(frames - 1, 1)
        monkey.rotation_euler = (0, 0, 2 * math.pi * s)
        monkey.keyframe_insert("rotation_euler", frame=f)
        ball.location = (0.9, 2.0, 0.28 + 0.9 * abs(math.sin(3 * math.pi * s)))
        ball.keyframe_insert("location", frame=f)
        box.location = (-1.2 + 2.4 * s, 3.6, 0.25)
        box.keyframe_insert("location", frame=f)
        angle = 0.6 * math.sin(2 * math.pi * s)
        bar.rotation_euler = (0, angle, 0)
        bar.location = (0.2 - 0.6 * math.sin(angle), 2.9, 2.4 - 0.6 * math.cos(angle))
        bar.keyframe_insert("rotation_euler", frame=f)
        bar.keyframe_insert("location", frame=f)
    bpy.ops.object.light_add(type="SUN", location=(2, -2, 5), rotation=(0.7, 0.3, 0.4))
    bpy.context.object.data.energy = 3.0
    bpy.ops.object.light_add(type="AREA", location=(-1.5, 0.0, 3.5))
    bpy.context.object.data.energy = 300.0
    bpy.context.object.data.size = 2.0
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.3
    scene.world = world


def place_rig(n: int, arc_degrees: float, radius: float) -> list[bpy.types.Object]:
    """cam00 at the arc's centre (the test view); the others in pairs mirrored about it, spread over the arc,
    alternately raised and lowered; with an odd count of others, one more above cam00."""
    target = Vector((0.0, 2.4, 0.8))
    pairs = (n - 1) // 2
    spots = [(0.0, 0.0)]
    for p in range(pairs):
        a = arc_degrees / 2 * (p + 1) / pairs
        rise = 0.3 if p % 2 == 0 else -0.2
        spots += [(-a, rise), (a, rise)]
    if (n - 1) % 2:
        spots.append((0.0, 0.6))
    cams = []
    for i, (a, rise) in enumerate(spots):
        t = math.radians(a)
        loc = target + Vector((radius * math.sin(t), -radius * math.cos(t), 0.4 + rise))
        data = bpy.data.cameras.new(f"cam{i:02d}")
        data.lens, data.sensor_width, data.sensor_fit = 35.0, 36.0, "HORIZONTAL"
        cam = bpy.data.objects.new(f"cam{i:02d}", data)
        bpy.context.scene.collection.objects.link(cam)
        cam.location = loc
        cam.rotation_euler = (target - loc).to_track_quat("-Z", "Y").to_euler()
        cams.append(cam)
    return cams


def depth_range(scene: bpy.types.Scene, cam: bpy.types.Object, width: int, height: int) -> list[float]:
    """Visible z-depths over a 32 x 24 pixel grid and frames 0, middle, last: the 0.1 / 99.9 percentiles."""
    bpy.context.view_layer.update()  # a camera added by script has its matrix_world only after an update
    mw = cam.matrix_world.copy()
    rot = mw.to_3x3()
    fx = cam.data.lens / cam.data.sensor_width * width
    forward = -(rot @ Vector((0, 0, 1)))
    depths = []
    for f in (scene.frame_start, (scene.frame_start + scene.frame_end) // 2, scene.frame_end):
        scene.frame_set(f)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for j in range(24):
            for i in range(32):
                u = (i + 0.5) / 32 * width - width / 2
                v = (j + 0.5) / 24 * height - height / 2
                d = (rot @ Vector((u / fx, -v / fx, -1.0))).normalized()
                hit, loc, *_ = scene.ray_cast(depsgraph, mw.translation, d)
                if hit:
                    depths.append((loc - mw.translation).dot(forward))
    depths.sort()
    return [depths[int(0.001 * (len(depths) - 1))], depths[int(0.999 * (len(depths) - 1))]]


def main() -> None:
    args = parse()
    build_scene(args.frames, args.surfaces)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 3
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "PNG"
    cams = place_rig(args.cameras, args.arc_degrees, args.radius)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    record = []
    for cam in cams:
        bounds = depth_range(scene, cam, args.width, args.height)
        c2w = [list(row) for row in cam.matrix_world]
        record.append({"name": cam.name, "c2w": c2w, "near_far": bounds,
                       "focal": cam.data.lens / cam.data.sensor_width * args.width})
        scene.camera = cam
        for f in range(args.frames):
            scene.frame_set(f)
            scene.render.filepath = str(out / "png" / cam.name / f"{f:03d}.png")
            bpy.ops.render.render(write_still=True)
    (out / "cameras.json").write_text(json.dumps({"width": args.width, "height": args.height,
                                                  "frames": args.frames, "cameras": record}, indent=1))


main()
