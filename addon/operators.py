"""Operators: add a black hole (an empty whose display size is its horizon)."""

import math

import bpy
from bpy.props import FloatProperty, FloatVectorProperty


def horizon_radius(mass: float, spin: float) -> float:
    """Outer horizon r₊ = m (1 + √(1 − χ²)) in M, χ = a/m."""
    return mass * (1.0 + math.sqrt(max(0.0, 1.0 - spin * spin)))


class GRAVLENSX_OT_black_hole_add(bpy.types.Operator):
    """Add a black hole at the 3D cursor"""

    bl_idname = "gravlensx.black_hole_add"
    bl_label = "Black Hole"
    bl_options = {"REGISTER", "UNDO"}

    # No hard limits here: out-of-range values are refused with a message
    # instead of being clamped silently.
    location: FloatVectorProperty(name="Location", subtype="TRANSLATION", size=3)
    mass: FloatProperty(name="Mass", default=1.0)
    spin: FloatProperty(name="Spin a/M", default=0.0)

    def execute(self, context):
        if not (self.mass > 0 and math.isfinite(self.mass)):
            self.report({"ERROR"}, f"mass: must be positive, got {self.mass}")
            return {"CANCELLED"}
        if not (abs(self.spin) <= 1.0):
            self.report({"ERROR"}, f"spin: |a/M| must be at most 1, got {self.spin}")
            return {"CANCELLED"}
        units = context.scene.gravlensx.units_per_mass
        obj = bpy.data.objects.new("Black Hole", None)
        obj.empty_display_type = "SPHERE"
        obj.empty_display_size = horizon_radius(self.mass, self.spin) * units
        obj.location = self.location
        obj.gravlensx.is_black_hole = True
        obj.gravlensx.mass = self.mass
        obj.gravlensx.spin = self.spin
        context.collection.objects.link(obj)
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        return {"FINISHED"}

    def invoke(self, context, event):
        self.location = context.scene.cursor.location
        return self.execute(context)


CLASSES = (GRAVLENSX_OT_black_hole_add,)
