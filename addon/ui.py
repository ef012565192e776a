"""Panels: render settings (Render properties), passes (View Layer properties), Gaussians (Object Data), Optimize
(3D Viewport sidebar, Splatray tab)."""

from __future__ import annotations

import bpy

from . import engine, gaussian_object as go
from .operators import colour, edit, io_splats, optimize


def split_layout(layout):
    """The layout with labels beside their fields and no animation decorators, as Blender's own panels."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


class _SplatrayPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    COMPAT_ENGINES = {"SPLATRAY"}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class SPLATRAY_PT_render(_SplatrayPanel, bpy.types.Panel):
    bl_label = "Splatray"
    bl_context = "render"

    def draw(self, context):
        layout = split_layout(self.layout)
        settings = context.scene.splatray
        colour.draw_view_transform_warning(layout, context.scene)
        layout.prop(settings, "method")
        column = layout.column(align=True)
        column.prop(settings, "samples", text="Render Samples")
        column.prop(settings, "preview_samples", text="Viewport Samples")
        heading = layout.column(heading="Noise Threshold")
        row = heading.row(align=True)
        row.prop(settings, "use_adaptive_sampling", text="")
        sub = row.row()
        sub.active = settings.use_adaptive_sampling
        sub.prop(settings, "adaptive_threshold", text="")
        sub = layout.column()
        sub.active = settings.use_adaptive_sampling
        sub.prop(settings, "adaptive_min_samples")
        row = layout.row(align=True)
        row.prop(settings, "seed")
        row.prop(settings, "use_animated_seed", text="", icon="TIME")
        layout.prop(context.scene.render, "film_transparent", text="Transparent Film")


class _RenderSubpanel(_SplatrayPanel):
    """A closed-by-default section of the Render panel."""
    bl_context = "render"
    bl_parent_id = "SPLATRAY_PT_render"
    bl_options = {"DEFAULT_CLOSED"}


class SPLATRAY_PT_light_paths(_RenderSubpanel, bpy.types.Panel):
    bl_label = "Light Paths"

    def draw(self, context):
        layout = split_layout(self.layout)
        settings = context.scene.splatray
        column = layout.column(align=True)
        column.prop(settings, "max_bounces")
        column = layout.column(align=True)
        column.prop(settings, "diffuse_bounces")
        column.prop(settings, "glossy_bounces")
        column.prop(settings, "transmission_bounces")
        column.prop(settings, "transparent_bounces")
        layout.prop(settings, "russian_roulette_after")
        column = layout.column(align=True)
        column.prop(settings, "sample_clamp_direct")
        column.prop(settings, "sample_clamp_indirect")
        layout.prop(settings, "blur_glossy")
        column = layout.column(heading="Caustics", align=True)
        column.prop(settings, "caustics_reflective", text="Reflective")
        column.prop(settings, "caustics_refractive", text="Refractive")


class SPLATRAY_PT_denoising(_RenderSubpanel, bpy.types.Panel):
    bl_label = "Denoising"

    def draw(self, context):
        layout = split_layout(self.layout)
        settings = context.scene.splatray
        for heading, prefix, use in (("Render", "", "use_denoising"), ("Viewport", "preview_", "use_preview_denoising")):
            column = layout.column(heading=heading)
            column.prop(settings, use, text="Denoise")
            sub = column.column()
            sub.active = getattr(settings, use)
            sub.prop(settings, f"{prefix}denoiser", text="Denoiser")
            for name in ("input_passes", "prefilter", "quality"):
                sub.prop(settings, f"{prefix}denoising_{name}")


class SPLATRAY_PT_render_advanced(_RenderSubpanel, bpy.types.Panel):
    bl_label = "Gaussians"

    def draw(self, context):
        layout = split_layout(self.layout)
        settings = context.scene.splatray
        column = layout.column()
        column.active = settings.method == "kbuffer"
        column.prop(settings, "k")
        column = layout.column(align=True)
        column.prop(settings, "alpha_min")
        column.prop(settings, "alpha_max")
        column.prop(settings, "transmittance_min")
        layout.prop(settings, "bound_scale")
        layout.prop(settings, "sh_view")
        column = layout.column(align=True, heading="Volume")
        column.active = settings.method == "volume"
        for name in settings.VOLUME:
            column.prop(settings, name)


class SPLATRAY_PT_passes(_SplatrayPanel, bpy.types.Panel):
    bl_label = "Passes"
    bl_context = "view_layer"

    def draw(self, context):
        layout = split_layout(self.layout)
        for heading in dict.fromkeys(p.heading for p in engine.PASSES):
            column = layout.column(heading=heading, align=True)
            for p in engine.PASSES:
                if p.heading == heading:
                    column.prop(engine.toggle_owner(context.view_layer, p), p.toggle)


class SPLATRAY_PT_gaussians(bpy.types.Panel):
    bl_label = "Gaussians"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return go.is_gaussian_object(context.object)

    def draw(self, context):
        layout = split_layout(self.layout)
        data = context.object.data
        column = layout.column()
        kind = "native splats" if go.is_native_splats(data) else "mesh cloud"
        column.label(text=f"{go.point_count(data):,} Gaussians, SH degree "
                          f"{go.sh_coefficient_count(data) ** 0.5 - 1:.0f} ({kind})")
        column.prop(data.splatray, "file_axes")
        column.prop(data.splatray, "color_space")
        column.prop(data.splatray, "source")
        modifier = context.object.modifiers.get(go.DISPLAY_MODIFIER)
        if modifier is not None and modifier.node_group is not None:
            column = layout.column(heading="Viewport Points", align=True)
            for name, owner, prop in go.display_inputs(modifier):
                column.prop(owner, prop, text=name)
        column = layout.column(align=True)
        column.operator(edit.SPLATRAY_OT_crop.bl_idname, icon="MOD_BOOLEAN")
        column.operator(edit.SPLATRAY_OT_prune.bl_idname, icon="TRASH")
        column.operator(edit.SPLATRAY_OT_apply_transform.bl_idname, icon="OBJECT_ORIGIN")
        if go.native_splats_supported():
            target = "MESH" if go.is_native_splats(data) else "NATIVE"
            label = dict((key, name) for key, name, _ in go.REPRESENTATION_ITEMS)[target]
            column.operator(io_splats.SPLATRAY_OT_convert_splats.bl_idname, text=f"Convert to {label}",
                            icon="FILE_REFRESH").representation = target
        layout.operator(io_splats.SPLATRAY_OT_export_splats.bl_idname, icon="EXPORT")


class SPLATRAY_PT_optimize(bpy.types.Panel):
    """3D Viewport > Sidebar > Splatray: train a Gaussian scene from a dataset in the background."""

    bl_label = "Optimize Gaussians"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Splatray"

    def draw(self, context):
        layout = split_layout(self.layout)
        settings = context.scene.splatray_optimize
        job = optimize.current_job()
        running = job is not None and job.running
        column = layout.column()
        column.enabled = not running
        for name in settings.SHOWN:
            column.prop(settings, name)
        if running:
            layout.progress(factor=job.progress, type="BAR", text=job.status_text())
            layout.operator(optimize.SPLATRAY_OT_optimize_cancel.bl_idname, icon="CANCEL")
            return
        op = layout.operator(optimize.SPLATRAY_OT_optimize.bl_idname, icon="PLAY")
        for name in settings.SHOWN:  # the operator's properties are the same set
            setattr(op, name, getattr(settings, name))
        if job is not None:
            layout.label(text=job.status_text(), icon="ERROR" if job.state == "FAILED" else "INFO")


CLASSES = (SPLATRAY_PT_render, SPLATRAY_PT_light_paths, SPLATRAY_PT_denoising, SPLATRAY_PT_render_advanced,
           SPLATRAY_PT_passes,
           SPLATRAY_PT_gaussians, SPLATRAY_PT_optimize)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
