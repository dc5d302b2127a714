"""Settings stored on objects (a black hole) and on scenes (the renderer).
All animatable; limits keep values physical (|spin| ≤ 1, mass > 0)."""

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import compat, handlers


class GRAVLENSX_PG_object(bpy.types.PropertyGroup):
    is_black_hole: BoolProperty(name="Black Hole", description="This object is a black hole", default=False)
    mass: FloatProperty(
        name="Mass",
        description="Mass in units of M (see the scene's Units per M)",
        default=1.0,
        min=1e-6,
        soft_max=10.0,
    )
    spin: FloatProperty(
        name="Spin a/M",
        description="Spin about the object's local +Z, in units of the mass",
        default=0.0,
        min=-1.0,
        max=1.0,
    )
    capture_radius: FloatProperty(
        name="Capture Radius",
        description="Rays closer than this (in M) end as captured; 0 = automatic (horizon test only)",
        default=0.0,
        min=0.0,
        soft_max=10.0,
    )
    disk_enabled: BoolProperty(name="Accretion Disk", default=False)
    disk_inner_radius: FloatProperty(
        name="Inner Radius", description="In M; 0 = the prograde ISCO", default=0.0, min=0.0, soft_max=50.0
    )
    disk_outer_radius: FloatProperty(name="Outer Radius", description="In M", default=15.0, min=0.01, soft_max=200.0)
    disk_texture: PointerProperty(
        name="Texture", type=bpy.types.Image, description="Planar disk texture; none = procedural temperature profile"
    )
    disk_brightness: FloatProperty(name="Brightness", default=1.0, min=0.0, soft_max=10.0)
    disk_relativistic: BoolProperty(
        name="Relativistic", description="Keplerian redshift and Doppler beaming", default=False
    )


METHODS = [
    ("AUTO", "Auto", "Neural fields when valid ones and a GPU are there, else Adaptive"),
    ("ADAPTIVE", "Adaptive", "Dormand–Prince 5(4) with error control (accurate and fast)"),
    ("RK4", "RK4", "Fixed-step fourth-order Runge–Kutta"),
    ("EULER", "Euler", "The paper's fixed-step baseline (slow)"),
    ("NEURAL", "Neural", "Trained neural geodesic fields (Train Fields first); untrusted rays are traced classically"),
]

PRESETS = [
    ("FAST", "Fast", "Minutes on a CPU (about 15 for two holes on 2 cores)"),
    ("PAPER", "Paper", "The paper's network sizes and sample counts: for a GPU, hours"),
    ("TEST", "Test", "Seconds; rough fields for trying the workflow"),
]

TRUST = [
    ("STRICT", "Strict", "Keep a neural pixel only where it is within about a pixel of the classical one"),
    (
        "LEAN",
        "Lean",
        "Trace fewer rays classically, for less accuracy (no conservation check, spots may disagree by 2 px): "
        "for a GPU, where a classical ray costs more than its network samples",
    ),
]


MOTIONS = [
    ("REST", "At Rest", "The camera is at rest (the frame-dragged normal observer inside an ergosphere)"),
    (
        "ORBIT",
        "Orbit",
        "A prograde circular orbit about the chosen hole at its Kepler speed "
        "(the camera must lie in the hole's equatorial plane: its local XY plane, "
        "or the world XY plane for a hole with no spin)",
    ),
    ("FREE_FALL", "Free Fall", "Falling radially into the chosen hole from rest far away (non-spinning holes)"),
    ("NORMAL", "Frame Dragged", "The normal observer, carried round by a spinning hole's frame dragging"),
    ("VELOCITY", "Velocity", "A given velocity, in units of the speed of light"),
]


def _is_black_hole(self, obj) -> bool:
    return bool(obj.gravlensx.is_black_hole)


def _wiring_changed(self, context):
    handlers.settings_changed(self.id_data)


def _orbit_timing_changed(self, context):
    # An animated orbit's driver reads the setting from the evaluated scene.
    self.id_data.update_tag()


class GRAVLENSX_PG_scene(bpy.types.PropertyGroup):
    enabled: BoolProperty(
        name="Lensed Background",
        description="Render the lensed background under the scene",
        default=False,
        update=_wiring_changed,
    )
    method: EnumProperty(name="Method", items=METHODS, default="AUTO")
    tolerance: FloatProperty(
        name="Tolerance",
        description="Adaptive: position error per step, in M",
        default=1e-6,
        min=1e-12,
        max=1e-2,
        precision=8,
    )
    sky_radius: FloatProperty(
        name="Sky Radius",
        description="Radius of the sky sphere around the camera, in M "
        "(Output Image and Environment; Lensed Scene sets its own far boundary)",
        default=1000.0,
        min=1.0,
        soft_max=1e6,
    )
    sky_image: PointerProperty(
        name="Sky",
        type=bpy.types.Image,
        description="Equirectangular sky; none = the World's environment texture, else a procedural grid",
    )
    units_per_mass: FloatProperty(
        name="Units per M", description="Blender units per mass unit M", default=1.0, min=1e-6, soft_max=1000.0
    )
    output: EnumProperty(
        name="Output",
        items=[
            ("IMAGE", "Image", "Composite the lensed background under the render"),
            (
                "ENVIRONMENT",
                "Environment",
                "A lensed equirectangular environment from the camera, as the World background",
            ),
            (
                "SCENE",
                "Lensed Scene",
                "Cycles renders the scene itself through the holes, with a custom camera: "
                "camera rays bend to the objects they meet (Blender 4.5+)",
            ),
        ],
        default="IMAGE",
        update=_wiring_changed,
    )
    map_dir: StringProperty(
        name="Map Folder",
        subtype="DIR_PATH",
        default="//gravlensx_map",
        options=compat.PATH_OPTIONS,
        description="Lensed Scene: where each frame's lensing map is written "
        "(relative to the .blend, so a render farm finds it)",
    )
    map_scale: IntProperty(
        name="Map Detail",
        description="Lensed Scene: lensing-map samples per pixel along each axis",
        default=1,
        min=1,
        max=4,
    )
    save_passes: BoolProperty(
        name="Save Passes",
        description="Write the lensed passes (combined, sky, disk, alpha, direction) "
        "as one multilayer EXR beside each rendered frame",
        default=False,
    )
    neural_preset: EnumProperty(
        name="Fields Preset", items=PRESETS, default="FAST", description="Size and training effort of the neural fields"
    )
    neural_trust: EnumProperty(
        name="Trust",
        items=TRUST,
        default="STRICT",
        description="Which neural rays are kept and which are traced classically",
    )
    fields_dir: StringProperty(
        name="Fields Folder",
        subtype="DIR_PATH",
        default="//gravlensx_fields",
        options=compat.PATH_OPTIONS,
        description="Where trained fields are saved and looked up "
        "(relative to the .blend, so a render farm finds them)",
    )
    stars: BoolProperty(
        name="Stars",
        default=False,
        description="Point stars on the sky, drawn in every lensed image of each, brightened by its magnification",
    )
    star_density: FloatProperty(
        name="Density",
        description="Stars per square degree over the whole sky",
        default=0.5,
        min=0.0,
        max=240.0,
        soft_max=10.0,
    )
    star_brightness: FloatProperty(
        name="Brightness",
        description="Flux of the faintest stars (1: a faint dot at 1080p); the brightest are 10⁴ times brighter",
        default=1.0,
        min=0.0,
        soft_max=100.0,
    )
    star_seed: IntProperty(name="Seed", description="Which random star field", default=1, min=0)
    camera_motion: EnumProperty(
        name="Camera Motion",
        items=MOTIONS,
        default="REST",
        description="How the camera moves: its speed aberrates every direction and shifts the light's colour",
    )
    motion_hole: PointerProperty(
        name="Hole",
        type=bpy.types.Object,
        poll=_is_black_hole,
        description="The black hole the camera orbits or falls into (none: the scene's only hole)",
    )
    orbit_time_scale: FloatProperty(
        name="Time per Frame",
        description="Coordinate time per animation frame, in M: how fast Animate Orbit carries the camera round "
        "(at 10 M from a hole of mass 1, 1 M per frame goes round in 199 frames)",
        default=1.0,
        min=0.0,
        soft_max=100.0,
        update=_orbit_timing_changed,
    )
    camera_velocity: FloatVectorProperty(
        name="Velocity",
        size=3,
        default=(0.0, 0.0, 0.0),
        soft_min=-0.99,
        soft_max=0.99,
        subtype="XYZ",
        description="Camera velocity in world axes, in units of the speed of light (animatable)",
    )
    doppler_shift: BoolProperty(
        name="Doppler Shift",
        default=True,
        description="Brighten and blue the light ahead of a moving camera, dim and redden it behind "
        "(off: aberration only)",
    )
    environment_height: IntProperty(
        name="Environment Height",
        description="Rows of the lensed environment (its width is twice that)",
        default=1024,
        min=16,
        soft_max=8192,
    )


CLASSES = (GRAVLENSX_PG_object, GRAVLENSX_PG_scene)


def attach():
    bpy.types.Object.gravlensx = PointerProperty(type=GRAVLENSX_PG_object)
    bpy.types.Scene.gravlensx = PointerProperty(type=GRAVLENSX_PG_scene)


def detach():
    del bpy.types.Scene.gravlensx
    del bpy.types.Object.gravlensx
