"""What a physically based render of one panorama costs here: Blender's Cycles on the CPU.

    pip install bpy            # Blender as a Python module (Python 3.11), about 370 MB
    python bench/cycles_cost.py [--size 1024x512] [--samples 16 64] [--out bench/out/cycles]

Builds one room (4.5 x 3.6 m, 2.6 m high) with a window, a door opening, sunlight through
the window, a ceiling lamp and two furniture blocks, puts an equirectangular camera at
1.45 m, and renders it with Cycles on the CPU (all cores, OpenImageDenoise) at each sample
count. It prints seconds per pano and writes the renders, to look at beside the ray
caster's. Nothing here is used by the pipeline; it measures whether renders like these fit
a training set's budget.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


def build_room(bpy) -> None:  # noqa: ANN001 - bpy is imported by main
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene

    def material(name: str, colour: tuple[float, float, float], roughness: float = 0.8):
        mat = bpy.data.materials.new(name)
        mat.use_nodes = True
        shader = mat.node_tree.nodes["Principled BSDF"]
        shader.inputs["Base Color"].default_value = (*colour, 1.0)
        shader.inputs["Roughness"].default_value = roughness
        return mat

    def block(name: str, size: tuple, location: tuple, mat) -> None:  # noqa: ANN001
        bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
        obj = bpy.context.object
        obj.name = name
        obj.scale = size
        obj.data.materials.append(mat)

    wall = material("wall", (0.8, 0.78, 0.72))
    floor = material("carpet", (0.35, 0.3, 0.25), 1.0)
    wood = material("wood", (0.45, 0.25, 0.1), 0.5)
    w, d, h, t = 4.5, 3.6, 2.6, 0.12
    block("floor", (w, d, t), (0, 0, -t / 2), floor)
    block("ceiling", (w, d, t), (0, 0, h + t / 2), wall)
    block("wall_n", (w, t, h), (0, d / 2 + t / 2, h / 2), wall)
    block("wall_w", (t, d, h), (-w / 2 - t / 2, 0, h / 2), wall)
    # east wall with a door opening (0.9 m wide, 2.0 m high)
    block("wall_e1", (t, d / 2 - 0.45, h), (w / 2 + t / 2, -(d / 4 + 0.225), h / 2), wall)
    block("wall_e2", (t, d / 2 - 0.45, h), (w / 2 + t / 2, d / 4 + 0.225, h / 2), wall)
    block("wall_e3", (t, 0.9, h - 2.0), (w / 2 + t / 2, 0, 2.0 + (h - 2.0) / 2), wall)
    # south wall with a window (1.4 m wide, 0.9-2.1 m)
    block("wall_s1", (w / 2 - 0.7, t, h), (-(w / 4 + 0.35), -d / 2 - t / 2, h / 2), wall)
    block("wall_s2", (w / 2 - 0.7, t, h), (w / 4 + 0.35, -d / 2 - t / 2, h / 2), wall)
    block("wall_s3", (1.4, t, 0.9), (0, -d / 2 - t / 2, 0.45), wall)
    block("wall_s4", (1.4, t, h - 2.1), (0, -d / 2 - t / 2, 2.1 + (h - 2.1) / 2), wall)
    block("dresser", (1.2, 0.5, 0.8), (-1.2, d / 2 - 0.3, 0.4), wood)
    block("bed", (1.6, 2.0, 0.5), (0.8, 0.6, 0.25), material("linen", (0.7, 0.7, 0.75)))

    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(55), 0, math.radians(20)))
    bpy.context.object.data.energy = 4.0
    bpy.ops.object.light_add(type="POINT", location=(0, 0, h - 0.2))
    bpy.context.object.data.energy = 150.0
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    scene.world = world

    bpy.ops.object.camera_add(location=(-0.3, -0.2, 1.45), rotation=(math.pi / 2, 0, 0))
    camera = bpy.context.object
    camera.data.type = "PANO"
    camera.data.panorama_type = "EQUIRECTANGULAR"
    scene.camera = camera


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1024x512")
    parser.add_argument("--samples", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--out", type=Path, default=Path("bench/out/cycles"))
    args = parser.parse_args()
    try:
        import bpy
    except ImportError:
        print("bpy is not installed (pip install bpy, Python 3.11): nothing measured")
        return 1
    width, height = (int(x) for x in args.size.split("x"))
    build_room(bpy)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = True
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"Blender {bpy.app.version_string}, Cycles on the CPU, {width}x{height}")
    for samples in args.samples:
        scene.cycles.samples = samples
        scene.render.filepath = str((args.out / f"room_{samples}spp.png").resolve())
        start = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        print(f"{samples:4d} samples + denoiser: {time.perf_counter() - start:.1f} s per pano")
    return 0


if __name__ == "__main__":
    sys.exit(main())
