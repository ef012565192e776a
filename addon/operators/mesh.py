"""Object > Splats to Mesh: the active Gaussian object's surface as a mesh object with a UV map and its baked
texture in a material (splatray.meshing); the cloud is kept.

Invoked from the UI it runs in a worker thread (the engine's renders release the GIL) while a timer shows each
stage's progress in the status bar; Esc cancels. exec (scripts, tests) runs it in place."""

from __future__ import annotations

import threading

import numpy as np

import bpy
from bpy.props import FloatProperty, IntProperty

from .. import gaussian_object as go

TICK = 0.1  # seconds between two looks at the worker


def build_object(context, source, textured) -> bpy.types.Object:
    """A mesh object placed as `source`, from a splatray.meshing.TexturedMesh."""
    name = f"{source.name} Mesh"
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(textured.vertices))
    mesh.vertices.foreach_set("co", textured.vertices.astype(np.float32).ravel())
    count = len(textured.faces)
    mesh.loops.add(3 * count)
    mesh.loops.foreach_set("vertex_index", textured.faces.astype(np.int32).ravel())
    mesh.polygons.add(count)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * count, 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    uv_layer = mesh.uv_layers.new(name="UVMap")
    uv_layer.data.foreach_set("uv", textured.uvs[textured.faces].astype(np.float32).ravel())
    mesh.shade_smooth()

    height, width = textured.texture.shape[:2]
    image = bpy.data.images.new(f"{name} Texture", width, height)
    rgba = np.concatenate([textured.texture, np.full((height, width, 1), 255, np.uint8)], -1)
    image.pixels.foreach_set((rgba[::-1].astype(np.float32) / 255).ravel())  # Blender's rows start at the bottom
    image.pack()

    material = bpy.data.materials.new(name)
    if material.node_tree is None:  # Blender before 5.0 (its materials have nodes from then on)
        material.use_nodes = True
    nodes = material.node_tree.nodes
    shader = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    shader.inputs["Roughness"].default_value = 1.0
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.location = (shader.location.x - 320, shader.location.y)
    material.node_tree.links.new(texture.outputs["Color"], shader.inputs["Base Color"])
    mesh.materials.append(material)

    obj = bpy.data.objects.new(name, mesh)
    obj.matrix_world = source.matrix_world
    (source.users_collection[0] if source.users_collection else context.collection).objects.link(obj)
    return obj


class SPLATRAY_OT_splats_to_mesh(bpy.types.Operator):
    """Make a textured mesh of the active Gaussian object's surface (its depth from views all around, fused; UVs by
    xatlas; the texture baked from the splats). The cloud is kept"""

    bl_idname = "splatray.splats_to_mesh"
    bl_label = "Splats to Mesh"
    bl_options = {"REGISTER", "UNDO"}

    voxel: FloatProperty(name="Voxel Size", default=0.0, min=0.0, subtype="DISTANCE",
                         description="Voxel size of the surface in object units (0: the cloud's extent / Resolution)")
    resolution: IntProperty(name="Resolution", default=192, min=8, max=2048,
                            description="Voxels along the longest side when Voxel Size is 0")
    truncation: FloatProperty(name="Truncation", default=2.0, min=1.0, max=64.0,
                              description="The distance field's band in voxels (wider: fuller thin parts and "
                                          "silhouette, rounder edges)")
    triangles: IntProperty(name="Triangles", default=200_000, min=100, description="Most triangles kept")
    texture: IntProperty(name="Texture Size", default=2048, min=16, max=16384, description="Texels on a side")
    padding: IntProperty(name="Padding", default=4, min=0, max=64, description="Texels between two UV charts")

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT" and context.active_object is not None \
            and go.is_gaussian_object(context.active_object)

    def settings(self):
        from splatray.meshing import MeshSettings
        return MeshSettings(voxel=self.voxel or None, resolution=self.resolution, truncation=self.truncation,
                            triangles=self.triangles,
                            texture=self.texture, padding=self.padding)

    def start(self, context):
        """The cloud, its colour space and the settings; a ValueError names what is wrong."""
        source = context.active_object
        cloud = go.read_cloud(source.data).sanitized()
        return source, cloud, getattr(source.data.splatray, "color_space", "srgb"), self.settings()

    def execute(self, context):
        from splatray.meshing import STAGES, mesh_cloud
        wm = context.window_manager
        try:
            source, cloud, color_space, settings = self.start(context)
            wm.progress_begin(0, len(STAGES))
            try:
                textured = mesh_cloud(cloud, settings, color_space,
                                      lambda stage, fraction: wm.progress_update(STAGES.index(stage) + fraction))
            finally:
                wm.progress_end()
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.finish(context, source, textured)
        return {"FINISHED"}

    def invoke(self, context, event):
        from splatray.meshing import STAGES, mesh_cloud
        try:
            self._source, cloud, color_space, settings = self.start(context)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self._cancel = threading.Event()
        self._state = {"stage": STAGES[0], "fraction": 0.0}

        def progress(stage, fraction):
            self._state.update(stage=stage, fraction=fraction)
            return not self._cancel.is_set()

        def work():
            try:
                self._state["result"] = mesh_cloud(cloud, settings, color_space, progress)
            except BaseException as error:  # handed to the modal handler
                self._state["error"] = error

        self._worker = threading.Thread(target=work, name="splatray-mesh", daemon=True)
        self._worker.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(TICK, window=context.window)
        wm.progress_begin(0, len(STAGES))
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        from splatray.meshing import STAGES
        from splatray.render import RenderCancelled
        if event.type == "ESC":
            self._cancel.set()
        if event.type != "TIMER":
            return {"RUNNING_MODAL" if self._worker.is_alive() else "PASS_THROUGH"}
        wm = context.window_manager
        stage = self._state["stage"]
        wm.progress_update(STAGES.index(stage) + self._state["fraction"])
        context.workspace.status_text_set(f"Splats to Mesh: {stage} {100 * self._state['fraction']:.0f}% (Esc "
                                          "cancels)")
        if self._worker.is_alive():
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        error = self._state.get("error")
        if isinstance(error, RenderCancelled):
            self.report({"WARNING"}, "Splats to Mesh cancelled")
            return {"CANCELLED"}
        if error is not None:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.finish(context, self._source, self._state["result"])
        return {"FINISHED"}

    def finish(self, context, source, textured) -> None:
        obj = build_object(context, source, textured)
        self.report({"INFO"}, f"{obj.name}: {len(textured.faces):,} triangles, texture "
                              f"{textured.texture.shape[1]}x{textured.texture.shape[0]}")


def menu_object(self, context):
    self.layout.operator(SPLATRAY_OT_splats_to_mesh.bl_idname)


def register() -> None:
    bpy.utils.register_class(SPLATRAY_OT_splats_to_mesh)
    bpy.types.VIEW3D_MT_object.append(menu_object)


def unregister() -> None:
    bpy.types.VIEW3D_MT_object.remove(menu_object)
    bpy.utils.unregister_class(SPLATRAY_OT_splats_to_mesh)
