"""Render the README's Blender picture: the paper's two-hole scene with a few
ordinary Blender objects in front, composited over the lensed background,
against a real night sky (Blender's CC0 "night" studio-light HDRI as the
World) with point stars.

    python blend_examples/render_showcase.py docs/blender_render.png
"""

import sys
from pathlib import Path

import bpy
from mathutils import Vector

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import build_examples  # noqa: E402

# Below the disks' plane, looking up: the HDRI's horizon glow and trees fill
# its lower half, so this puts its stars behind the holes (as the README's
# night picture, scripts/readme_pictures.py).
CAMERA = ((0.0, 62.0, -14.0), (0.0, 0.0, 4.0))


out = Path(sys.argv[1] if len(sys.argv) > 1 else "blender_render.png").resolve()
build_examples.ensure_addon()
bpy.ops.wm.open_mainfile(filepath=str(HERE / "two_black_holes.blend"))
scene = bpy.context.scene
scene.render.resolution_percentage = 50
scene.cycles.samples = 32
build_examples.studio_world(scene, "night")
settings = scene.gravlensx
settings.sky_radius = 1000.0
settings.stars, settings.star_density, settings.star_brightness, settings.star_seed = True, 1.5, 4.0, 7
location, target = (Vector(v) for v in CAMERA)
scene.camera.location = location
scene.camera.rotation_euler = (target - location).to_track_quat("-Z", "Y").to_euler()
sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
sun.data.energy = 3.0
sun.rotation_euler = (0.6, 0.2, 2.4)
scene.collection.objects.link(sun)
for i, (x, colour) in enumerate([(-6, (0.9, 0.2, 0.1, 1)), (0, (0.8, 0.8, 0.85, 1)), (6, (0.1, 0.4, 0.9, 1))]):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.4, location=(x, 40, -15 + 1.5 * i), segments=48, ring_count=24)
    ball = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    mat = bpy.data.materials.new(f"Ball {i}")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = colour
    bsdf.inputs["Metallic"].default_value = 0.9 if i == 1 else 0.0
    bsdf.inputs["Roughness"].default_value = 0.25
    ball.data.materials.append(mat)
scene.render.filepath = str(out)
scene.render.image_settings.file_format = "PNG"
bpy.ops.render.render(write_still=True)
print(out)
