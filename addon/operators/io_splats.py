"""File > Import > Gaussian Splats (every format splatray reads: PLY, compressed PLY, .splat, SPZ, SOG, glTF / glb,
.ksplat) and File > Export > Gaussian Splats (every format it writes: PLY, compressed PLY, SPZ, SOG, glb; the
suffix picks it). The file filters, the drop handler's extensions and the menu labels come from splatray's
FORMATS table; export writes each format's defaults."""

from __future__ import annotations

import os
import time

import bpy
from bpy.props import CollectionProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper
from splatray.io import formats

from .. import gaussian_object as go
from . import colour

FILE_GLOB = formats.file_glob()
EXPORT_GLOB = formats.file_glob(formats.writable())
IMPORT_REPRESENTATION_ITEMS = ((("AUTO", "Automatic", "Native splats where Blender has them (5.3 and later), "
                                 "else a mesh cloud"),) + go.REPRESENTATION_ITEMS)
EXPORT_AXES_ITEMS = ((("AUTO", "As Imported", "The axes of the file the first object was imported from"),)
                     + go.AXES_ITEMS)


class SPLATRAY_OT_import_splats(bpy.types.Operator, ImportHelper):
    """Import Gaussian splat files (PLY, compressed PLY, .splat, SPZ, SOG, glTF, .ksplat) as Gaussian objects:
    native splats where Blender has them (5.3 and later), else mesh clouds"""

    bl_idname = "splatray.import_splats"
    bl_label = "Import Gaussian Splats"
    bl_options = {"REGISTER", "UNDO", "PRESET"}

    filter_glob: StringProperty(default=FILE_GLOB, options={"HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})
    file_axes: EnumProperty(name="File Axes", items=go.AXES_ITEMS, default="RDF",
                            description="The axis convention of the file: 3DGS / COLMAP files are converted to "
                                        "Blender's Z up (SH rotated too); 'Blender' keeps the file's axes")
    representation: EnumProperty(name="Representation", items=IMPORT_REPRESENTATION_ITEMS, default="AUTO",
                                 description="How the Gaussians live in the .blend")

    def paths(self) -> list[str]:
        names = [f.name for f in self.files if f.name]
        if names and self.directory:
            return [os.path.join(self.directory, name) for name in names]
        return [self.filepath]

    def invoke(self, context, event):
        if self.files and self.directory:  # dropped on the viewport: no file browser
            return self.execute(context)
        return ImportHelper.invoke(self, context, event)

    def execute(self, context):
        from splatray.io import recorded_color_space
        start = time.perf_counter()
        native = None if self.representation == "AUTO" else self.representation == "NATIVE"
        imported = []
        try:
            for path in self.paths():
                imported.append(go.import_file(path, self.file_axes, native=native))
                imported[-1].splatray.color_space = recorded_color_space(path)
        except (ValueError, OSError) as error:
            for data in imported:  # nothing of a failed import stays in the file
                go.remove_data(data)
            self.report({"ERROR"}, f"Splatray import failed: {error}")
            return {"CANCELLED"}
        for obj in context.view_layer.objects.selected:
            obj.select_set(False)
        collection = context.collection or context.scene.collection
        for data in imported:
            obj = go.new_gaussian_object(data, collection)
            obj.select_set(True)
            context.view_layer.objects.active = obj
        if any(isinstance(data, bpy.types.Mesh) for data in imported):
            show_colors_in_solid_mode(context)
        count = sum(go.point_count(data) for data in imported)
        self.report({"INFO"}, f"Imported {count:,} Gaussians in {time.perf_counter() - start:.2f} s")
        warning = colour.view_transform_warning(context.scene)
        if warning is not None:
            self.report({"WARNING"}, f"{warning} (Render Properties > Splatray: Use Standard View)")
        return {"FINISHED"}


class SPLATRAY_OT_export_splats(bpy.types.Operator, ExportHelper):
    """Export the selected Gaussian objects, with their transforms baked in, as one file (its suffix picks the format)"""

    bl_idname = "splatray.export_splats"
    bl_label = "Export Gaussian Splats"
    bl_options = {"REGISTER", "PRESET"}

    filename_ext = ".ply"
    check_extension = None  # the suffix the user types picks the format (splatray.io.formats), .ply by default
    filter_glob: StringProperty(default=EXPORT_GLOB, options={"HIDDEN"})
    file_axes: EnumProperty(name="File Axes", items=EXPORT_AXES_ITEMS, default="AUTO",
                            description="The axis convention written to the file")

    @classmethod
    def poll(cls, context):
        return bool(export_objects(context))

    def execute(self, context):
        import splatray as sr
        objects = export_objects(context)
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        try:
            cloud = go.export_cloud(objects, None if self.file_axes == "AUTO" else self.file_axes)
            sr.save(cloud, self.filepath)
        except (ValueError, OSError) as error:
            self.report({"ERROR"}, f"Splatray export failed: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Exported {len(cloud):,} Gaussians to {self.filepath}")
        return {"FINISHED"}


def show_colors_in_solid_mode(context) -> None:
    """Solid mode draws the clouds' colour attribute (Viewport Shading > Color: Attribute) in this screen's 3D
    views that still show the default material colour."""
    screen = getattr(context, "screen", None)
    for area in screen.areas if screen is not None else ():
        if area.type != "VIEW_3D":
            continue
        for space in area.spaces:
            if space.type == "VIEW_3D" and space.shading.color_type == "MATERIAL":
                space.shading.color_type = "VERTEX"  # shown as "Attribute"


def export_objects(context) -> list:
    selected = [o for o in context.selected_objects if go.is_gaussian_object(o)]
    if selected:
        return selected
    active = context.active_object
    return [active] if go.is_gaussian_object(active) else []


class SPLATRAY_OT_convert_splats(bpy.types.Operator):
    """Convert the selected Gaussian objects between native splats (Blender 5.3's point clouds) and mesh clouds"""

    bl_idname = "splatray.convert_splats"
    bl_label = "Convert Gaussian Representation"
    bl_options = {"REGISTER", "UNDO"}

    representation: EnumProperty(name="To", items=go.REPRESENTATION_ITEMS, default="NATIVE")

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and bool(export_objects(context))

    def execute(self, context):
        native = self.representation == "NATIVE"
        selected = export_objects(context)
        active = getattr(context.view_layer.objects.active, "name", None)
        datablocks = list({o.data.name_full: o.data for o in selected}.values())
        names = {o.name for o in selected}
        try:
            for data in datablocks:
                for obj in go.convert_representation(data, native):
                    if obj.name in names:
                        obj.select_set(True)
                    if obj.name == active:
                        context.view_layer.objects.active = obj
        except ValueError as error:
            self.report({"ERROR"}, f"Splatray: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Converted {len(datablocks)} Gaussian cloud(s)")
        return {"FINISHED"}


class SPLATRAY_FH_splats(bpy.types.FileHandler):
    """Dropping splat files on the 3D viewport imports them (Blender offers its own PLY importer beside it)."""

    bl_idname = "SPLATRAY_FH_splats"
    bl_label = "Gaussian Splats"
    bl_import_operator = "splatray.import_splats"
    bl_file_extensions = formats.file_extensions()

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


def menu_import(self, context):
    self.layout.operator(SPLATRAY_OT_import_splats.bl_idname, text=f"Gaussian Splats {formats.menu_label()}")


def menu_export(self, context):
    self.layout.operator(SPLATRAY_OT_export_splats.bl_idname, text=f"Gaussian Splats {formats.menu_label(formats.writable())}")


CLASSES = (SPLATRAY_OT_import_splats, SPLATRAY_OT_export_splats, SPLATRAY_OT_convert_splats, SPLATRAY_FH_splats)


register_classes, unregister_classes = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister() -> None:
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    unregister_classes()
