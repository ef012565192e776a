"""Colour management for splats: Blender's default view transform (AgX) tone-maps the render, so splats no longer
look as they were trained to; the Standard view shows them exactly (docs/rendering_model.md, Colour). The render
panel says so and offers SPLATRAY_OT_use_standard_view; an import reports it once."""

from __future__ import annotations

import bpy

from .. import gaussian_object as go

STANDARD = "Standard"


def scene_has_splats(scene) -> bool:
    return any(go.is_gaussian_object(obj) for obj in scene.objects)


def view_transform_warning(scene) -> str | None:
    """The warning for `scene`, None when its view transform shows splats as trained (or it holds none)."""
    view = scene.view_settings.view_transform
    if view == STANDARD or not scene_has_splats(scene):
        return None
    return f"The {view} view transform changes how the splats look: the Standard view shows them as trained"


def draw_view_transform_warning(layout, scene) -> None:
    message = view_transform_warning(scene)
    if message is None:
        return
    box = layout.box()
    box.label(text=f"{scene.view_settings.view_transform} view: splats look other than trained", icon="ERROR")
    box.operator(SPLATRAY_OT_use_standard_view.bl_idname, icon="COLOR")


class SPLATRAY_OT_use_standard_view(bpy.types.Operator):
    """Set the scene's view transform to Standard, so that the render shows the splats as they were trained"""

    bl_idname = "splatray.use_standard_view"
    bl_label = "Use Standard View"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        context.scene.view_settings.view_transform = STANDARD
        self.report({"INFO"}, "View transform set to Standard")
        return {"FINISHED"}


register, unregister = bpy.utils.register_classes_factory((SPLATRAY_OT_use_standard_view,))
