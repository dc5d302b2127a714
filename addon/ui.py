"""Panels (Render and Object properties), the Add ▸ Black Hole and Render
menu entries, the F12 key and the Preferences."""

import bpy

from . import lensed, neural_setup, preview
from .errors import last_error_lines
from .state import SESSION


class GRAVLENSX_PT_render(bpy.types.Panel):
    bl_label = "GravLensX"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    def draw_header(self, context):
        self.layout.prop(context.scene.gravlensx, "enabled", text="")

    def draw(self, context):
        s = context.scene.gravlensx
        col = self.layout.column()
        col.active = s.enabled
        col.prop(s, "output")
        if s.output == "ENVIRONMENT":
            col.prop(s, "environment_height")
        if s.output == "SCENE":
            draw_lensed_scene(col, context.scene)
        col.prop(s, "method")
        if s.method in {"AUTO", "ADAPTIVE", "NEURAL"}:
            col.prop(s, "tolerance")
        if s.method in {"AUTO", "NEURAL"}:
            box = col.box()
            box.label(text="Neural fields (sky centred on the world origin)", icon="NETWORK_DRIVE")
            lack = neural_setup.missing_message()
            if lack is not None:
                row = box.column()
                row.alert = s.method == "NEURAL"
                row.label(text=lack[0].upper() + lack[1:], icon="ERROR")
                row.operator("gravlensx.install_torch", icon="IMPORT")
            box.prop(s, "neural_preset")
            box.prop(s, "neural_trust")
            box.prop(s, "fields_dir")
            box.operator("gravlensx.train_fields", icon="PLAY")
        col.prop(s, "save_passes")
        col.prop(s, "units_per_mass")
        draw_camera_motion(col, s)
        if s.output != "SCENE":  # Lensed Scene sets its far boundary itself
            col.prop(s, "sky_radius")
        col.template_ID(s, "sky_image", open="image.open")
        draw_stars(col, s)
        col.operator("gravlensx.trace_background", icon="RENDER_STILL")
        col.operator(
            "gravlensx.preview_toggle", icon="HIDE_OFF" if preview.running() else "HIDE_ON", depress=preview.running()
        )
        lines = last_error_lines()
        if lines:
            box = self.layout.box()
            box.alert = True
            heading, text = lines
            box.label(text=heading, icon="ERROR")
            box.label(text=text)


def draw_stars(col, s) -> None:
    col.prop(s, "stars")
    if s.stars:
        sub = col.column(align=True)
        sub.prop(s, "star_density")
        sub.prop(s, "star_brightness")
        sub.prop(s, "star_seed")
        if s.output == "SCENE":
            col.label(text="Lensed Scene: stars are drawn by Output Image and Environment only", icon="INFO")


def draw_camera_motion(col, s) -> None:
    col.prop(s, "camera_motion")
    if s.camera_motion in {"ORBIT", "FREE_FALL"}:
        col.prop(s, "motion_hole")
    if s.camera_motion == "ORBIT":
        row = col.row(align=True)
        row.prop(s, "orbit_time_scale")
        row.operator("gravlensx.animate_orbit", text="Animate Orbit", icon="ORIENTATION_GIMBAL")
    if s.camera_motion == "VELOCITY":
        col.prop(s, "camera_velocity")
    if s.camera_motion != "REST":
        col.prop(s, "doppler_shift")
        if s.output == "SCENE":
            col.label(text="Lensed Scene: directions aberrate; Cycles shades without Doppler", icon="INFO")


def draw_lensed_scene(col, scene) -> None:
    """Output Lensed Scene: its settings and what it does and does not lens."""
    s = scene.gravlensx
    why = lensed.unsupported(scene)
    box = col.box()
    if why is not None:
        box.alert = True
        box.label(text=why, icon="ERROR")
        return
    box.prop(s, "map_scale")
    box.prop(s, "map_dir")
    for i, line in enumerate(
        (
            "Camera rays bend to the objects they meet; Cycles shades them",
            "Only camera rays are lensed; light reaches surfaces straight",
            "Volumes are marched straight from their bounding surface",
            "Not lensed: hair curves, point clouds, Grease Pencil, lamp shapes",
            "Custom cameras run on CPU and OptiX devices; no depth of field",
        )
    ):
        box.label(text=line, icon="INFO" if i == 0 else "BLANK1")


class GRAVLENSX_PT_object(bpy.types.Panel):
    bl_label = "Black Hole"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.gravlensx.is_black_hole

    def draw(self, context):
        p = context.object.gravlensx
        col = self.layout.column()
        col.prop(p, "mass")
        col.prop(p, "spin")
        col.prop(p, "capture_radius")
        col.separator()
        col.prop(p, "disk_enabled")
        sub = col.column()
        sub.active = p.disk_enabled
        sub.prop(p, "disk_inner_radius")
        sub.prop(p, "disk_outer_radius")
        sub.prop(p, "disk_brightness")
        sub.prop(p, "disk_relativistic")
        sub.template_ID(p, "disk_texture", open="image.open")


def menu_add(self, context):
    self.layout.operator("gravlensx.black_hole_add", text="Black Hole", icon="SHADING_SOLID")


def menu_render(self, context):
    # Traces the lensed background with a progress bar and Esc to cancel, then renders.
    self.layout.operator("gravlensx.render_lensed", icon="RENDER_STILL")


class GRAVLENSX_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    torch_index_url: bpy.props.StringProperty(
        name="torch Index URL",
        default="",
        description="Where Install torch gets torch from: empty for the default (PyPI), "
        "e.g. https://download.pytorch.org/whl/cpu for the CPU-only build",
    )

    def draw(self, context):
        col = self.layout.column()
        col.label(text="Neural fields", icon="NETWORK_DRIVE")
        lack = neural_setup.missing_message()
        col.label(
            text="Ready: torch and gravlensx_neural found" if lack is None else lack[0].upper() + lack[1:],
            icon="CHECKMARK" if lack is None else "ERROR",
        )
        col.prop(self, "torch_index_url")
        col.operator("gravlensx.install_torch", icon="IMPORT")
        if SESSION.install_message:
            box = col.box()
            box.alert = SESSION.install_message.startswith("ERROR")
            box.label(text=SESSION.install_message)


def preferences(context) -> GRAVLENSX_AP_preferences:
    return context.preferences.addons[__package__].preferences


CLASSES = (GRAVLENSX_PT_render, GRAVLENSX_PT_object, GRAVLENSX_AP_preferences)

# F12 in the Screen keymap (where Blender binds render.render): while GravLensX
# is on, a still is traced with a progress bar and Esc before Blender renders
# it; off, the operator's poll fails and F12 renders as always.
KEYMAP = ("Screen", "EMPTY", "gravlensx.render_lensed", "F12")
_keymap_items: list = []


def attach():
    bpy.types.VIEW3D_MT_add.append(menu_add)
    bpy.types.TOPBAR_MT_render.append(menu_render)
    keyconfig = bpy.context.window_manager.keyconfigs.addon
    if keyconfig is not None:
        name, space, idname, key = KEYMAP
        km = keyconfig.keymaps.new(name=name, space_type=space)
        _keymap_items.append((km, km.keymap_items.new(idname, key, "PRESS")))


def detach():
    for km, item in _keymap_items:
        km.keymap_items.remove(item)
    _keymap_items.clear()
    bpy.types.TOPBAR_MT_render.remove(menu_render)
    bpy.types.VIEW3D_MT_add.remove(menu_add)
