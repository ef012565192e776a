"""Editing Gaussian clouds: crop to a box or sphere, prune by opacity or size, bake the object transform.

Each works on the selected Gaussian objects (native splats or mesh clouds) in Object Mode and rewrites their data
once (every point attribute is kept for the Gaussians that stay), so it is one undo step however many Gaussians it removes.
"""

from __future__ import annotations

import numpy as np

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty

from .. import gaussian_object as go


def gaussian_objects(context) -> list:
    return [o for o in context.selected_objects if go.is_gaussian_object(o)]


class _GaussianEdit:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and bool(gaussian_objects(context))


class SPLATRAY_OT_crop(_GaussianEdit, bpy.types.Operator):
    """Remove the Gaussians outside (or inside) a box or a sphere: the selected empty or mesh when there is one,
    else the centre and size given here (world space)"""

    bl_idname = "splatray.crop"
    bl_label = "Crop Gaussians"

    shape: EnumProperty(name="Shape", items=(("BOX", "Box", ""), ("SPHERE", "Sphere", "")), default="BOX")
    use_object: BoolProperty(name="Use Selected Object", default=True,
                             description="Crop to the selected non-Gaussian object (an empty's display size, or a "
                                         "mesh's bounding box), placed by its transform")
    center: FloatVectorProperty(name="Centre", subtype="TRANSLATION", size=3)
    size: FloatVectorProperty(name="Size", subtype="XYZ", size=3, default=(2, 2, 2), min=0)
    radius: FloatProperty(name="Radius", default=1.0, min=0)
    invert: BoolProperty(name="Invert", description="Remove the Gaussians inside instead", default=False)

    def region(self, context):
        """(world->unit-region matrix): a point is inside when its mapped coordinates have norm <= 1."""
        volume = next((o for o in context.selected_objects if not go.is_gaussian_object(o)
                       and o.type in {"EMPTY", "MESH"}), None) if self.use_object else None
        if volume is None:
            half = np.array(self.size, np.float64) / 2 if self.shape == "BOX" else np.full(3, self.radius)
            local = np.eye(4)
            local[:3, 3] = self.center
            return np.linalg.inv(local) / np.append(np.maximum(half, 1e-30), 1)[:, None]
        if volume.type == "EMPTY":
            centre, half = np.zeros(3), np.full(3, volume.empty_display_size)
        else:
            corners = np.array([tuple(c) for c in volume.bound_box])
            centre, half = (corners.min(0) + corners.max(0)) / 2, (corners.max(0) - corners.min(0)) / 2
            if self.shape == "SPHERE":
                half = np.full(3, half.max())
        to_local = np.linalg.inv(go.world_matrix(volume))
        to_local[:3] -= np.outer(centre, to_local[3])
        return to_local / np.append(np.maximum(half, 1e-30), 1)[:, None]

    def execute(self, context):
        to_unit = self.region(context)
        removed = 0
        for obj in gaussian_objects(context):
            data = obj.data
            points = np.empty(go.point_count(data) * 3, np.float32)
            data.attributes["position"].data.foreach_get("vector", points)
            world = points.reshape(-1, 3).astype(np.float64) @ go.world_matrix(obj)[:3, :3].T \
                + go.world_matrix(obj)[:3, 3]
            unit = world @ to_unit[:3, :3].T + to_unit[:3, 3]
            inside = (np.abs(unit).max(1) <= 1) if self.shape == "BOX" else (np.linalg.norm(unit, axis=1) <= 1)
            removed += go.keep_points(data, ~inside if self.invert else inside)
        self.report({"INFO"}, f"Removed {removed:,} Gaussians")
        return {"FINISHED"}


class SPLATRAY_OT_prune(_GaussianEdit, bpy.types.Operator):
    """Remove faint, tiny or huge Gaussians"""

    bl_idname = "splatray.prune"
    bl_label = "Prune Gaussians"

    min_opacity: FloatProperty(name="Minimum Opacity", default=0.05, min=0, max=1)
    min_size: FloatProperty(name="Minimum Size", description="Remove Gaussians whose largest scale is below this "
                            "(object space; 0: off)", default=0, min=0, precision=5)
    max_size: FloatProperty(name="Maximum Size", description="Remove Gaussians whose largest scale is above this "
                            "(object space; 0: off)", default=0, min=0, precision=4)

    def execute(self, context):
        removed = 0
        for obj in gaussian_objects(context):
            try:
                cloud = go.read_cloud(obj.data, f"object '{obj.name}'")
            except ValueError as error:
                self.report({"ERROR"}, str(error))
                return {"CANCELLED"}
            size = cloud.scales.max(1)
            keep = cloud.opacities >= self.min_opacity
            if self.min_size > 0:
                keep &= size >= self.min_size
            if self.max_size > 0:
                keep &= size <= self.max_size
            removed += go.keep_points(obj.data, keep)
        self.report({"INFO"}, f"Removed {removed:,} Gaussians")
        return {"FINISHED"}


class SPLATRAY_OT_apply_transform(_GaussianEdit, bpy.types.Operator):
    """Bake the objects' location, rotation and scale into their Gaussians (scales, rotations and SH too; Blender's
    own Apply Transform moves only the centres)"""

    bl_idname = "splatray.apply_transform"
    bl_label = "Apply Transform to Gaussians"

    def execute(self, context):
        for obj in gaussian_objects(context):
            if obj.data.users > 1:
                self.report({"ERROR"}, f"{obj.name}: its data is shared by {obj.data.users} users (make it single "
                            "user first)")
                return {"CANCELLED"}
        try:
            for obj in gaussian_objects(context):
                go.bake_transform(obj)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return {"FINISHED"}


CLASSES = (SPLATRAY_OT_crop, SPLATRAY_OT_prune, SPLATRAY_OT_apply_transform)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
