"""The Splatray render engine (bl_idname "SPLATRAY"): final renders with passes, and the viewport.

Final render: sync the depsgraph (sync.py), render the frame or its border with splatray.render (progress and
cancel through its callback; unless the film is transparent the camera rays that escape see the world, colour or
environment image, in the engine itself), convert to Blender's conventions (rows bottom-up, Depth = distance along
the view axis, 1e10 where empty) and deliver every pass with foreach_set. Errors go through
self.report({'ERROR'}, ...): an exception alone would save a blank frame.

Passes: PASSES (all linear, premultiplied where they are colours); each row makes its view-layer toggle, its line in
the Passes panel and its delivery.
"""

from __future__ import annotations

import traceback
from typing import NamedTuple

import numpy as np

import bpy

from . import sync

EMPTY_DEPTH = 1e10  # Blender's depth of pixels that see nothing


class Pass(NamedTuple):
    """One render pass: Blender's name and layout of it, the engine output it is made from, and its toggle."""

    name: str
    output: str          # the engine output (splatray.render.OUTPUTS); render_passes converts a few
    channels: int
    channel_ids: str
    kind: str            # Blender's pass type
    toggle: str          # the view layer's property that asks for it
    description: str     # what it holds (for ours, the toggle's tooltip)
    ours: bool = True    # the toggle is ours (ViewLayer.splatray), else Blender's own (ViewLayer)
    heading: str = "Include"  # the Passes panel's column


PASSES = (
    Pass("Combined", "rgba", 4, "RGBA", "COLOR", "use_pass_combined", "Linear premultiplied RGBA (always "
         "delivered)", ours=False),
    Pass("Depth", "depth", 1, "Z", "VALUE", "use_pass_z", "Blender's Z: the distance along the view axis, 1e10 "
         "where empty", ours=False),
    Pass("Normal", "normal", 3, "XYZ", "VECTOR", "use_pass_normal", "World-space shading normal of the first "
         "surface, averaged over the pixel's samples (0: none)", ours=False),
    Pass("Alpha", "rgba", 1, "A", "VALUE", "use_pass_alpha", "A pass with the coverage of the Gaussians and the "
         "surfaces (the Combined's alpha with Transparent Film; with an opaque film, from the two masks)"),
    Pass("Gaussian Mask", "gaussian_alpha", 1, "A", "VALUE", "use_pass_gaussian_mask", "The alpha of the Gaussians "
         "in front of the first surface (what the Gaussians cover of the pixel, seen directly)", heading="Masks"),
    Pass("Mesh Mask", "surface_coverage", 1, "A", "VALUE", "use_pass_mesh_mask", "The surface coverage: how much "
         "of the pixel's camera rays reach a surface, whatever Gaussians are in front of it", heading="Masks"),
)
PASS_OUTPUTS = {p.name: p.output for p in PASSES}
RESULT_PASSES = ("Combined", "Depth")  # a result's layer holds these already; the others are added to it
PASS_ALPHA = "Alpha"
MASK_PASSES = ("Gaussian Mask", "Mesh Mask")


def toggle_owner(view_layer, render_pass: Pass):
    return view_layer.splatray if render_pass.ours else view_layer


def asked_passes(view_layer) -> list[Pass]:
    """The passes `view_layer` asks for: Combined always (Blender's result is made of it), the others by toggle."""
    return [p for p in PASSES if p.name == "Combined" or getattr(toggle_owner(view_layer, p), p.toggle)]


def pass_outputs(view_layer, film_transparent: bool = True) -> tuple[str, ...]:
    """The engine outputs that the passes of `view_layer` are made from."""
    names = [p.name for p in asked_passes(view_layer)]
    if PASS_ALPHA in names and not film_transparent:
        names += MASK_PASSES  # the coverage under an opaque film comes from the masks (render_passes)
    return tuple(dict.fromkeys(PASS_OUTPUTS[name] for name in names))


def extra_passes(view_layer) -> list[tuple[str, int, str, str]]:
    """(name, channels, channel ids, type) of the passes beyond Combined and Depth that `view_layer` asks for."""
    return [(p.name, p.channels, p.channel_ids, p.kind) for p in asked_passes(view_layer)
            if p.name not in RESULT_PASSES]


class SplatrayRenderEngine(bpy.types.RenderEngine):
    bl_idname = "SPLATRAY"
    bl_label = "Splatray"
    bl_use_preview = False
    bl_use_postprocess = True
    bl_use_eevee_viewport = True  # Material Preview uses EEVEE; Rendered mode uses view_draw below

    def __init__(self, *args, **kwargs):
        # Runs several times per render: keep it cheap.
        super().__init__(*args, **kwargs)
        self._viewport = None

    def __del__(self):
        viewport = getattr(self, "_viewport", None)
        if viewport is not None:
            viewport.stop()

    # ------------------------------------------------------------------------------------------ final render

    def render(self, depsgraph):
        try:
            render_frame(self, depsgraph)
        except Cancelled:
            pass
        except Exception as error:  # noqa: BLE001 - every failure must reach the user as a failed render
            traceback.print_exc()
            self.report({"ERROR"}, f"Splatray: {error}")

    def update_render_passes(self, scene=None, renderlayer=None):
        for p in asked_passes(renderlayer):
            self.register_pass(scene, renderlayer, p.name, p.channels, p.channel_ids, p.kind)

    # -------------------------------------------------------------------------------------------- viewport

    def view_update(self, context, depsgraph):
        from .viewport import ViewportRender
        if self._viewport is None:
            self._viewport = ViewportRender(self)
        self._viewport.update(context, depsgraph)

    def view_draw(self, context, depsgraph):
        if self._viewport is not None:
            self._viewport.draw(context, depsgraph)


class Cancelled(Exception):
    pass


def render_frame(engine, depsgraph) -> None:
    """One frame of a final render into engine's result (denoised unless Denoise is off)."""
    import splatray as sr
    from splatray.denoise import denoise, required_outputs

    scene = depsgraph.scene
    settings = scene.splatray
    window = sync.frame_window(scene.render)
    engine.update_stats("", "Syncing scene")
    syncer = sync.SceneSync(test_break=engine.test_break)
    try:
        synced = syncer.sync(depsgraph)
    except sync.SyncCancelled:
        raise Cancelled() from None
    camera_object = engine.camera_override or scene.camera
    if camera_object is not None:
        camera_object = camera_object.evaluated_get(depsgraph)
    camera = sync.sync_camera(camera_object, scene.render, window, warn=syncer.warn_once)
    for message in syncer.warnings:
        engine.report({"WARNING"}, f"Splatray: {message}")

    options = settings.engine_settings(film_transparent=scene.render.film_transparent)
    options["seed"] = settings.seed + (scene.frame_current if settings.use_animated_seed else 0)
    options["threads"] = scene.render.threads if scene.render.threads_mode == "FIXED" else 0
    gaussians = synced.stats["gaussians"]
    label = f"Frame {scene.frame_current} | {gaussians:,} Gaussians"

    def progress(fraction: float) -> bool:
        engine.update_progress(fraction)
        engine.update_stats("", f"{label} | Rendering {100 * fraction:.0f}%")
        return not engine.test_break()

    denoising = settings.denoise_settings()
    outputs = pass_outputs(depsgraph.view_layer, scene.render.film_transparent)
    if denoising is not None:
        outputs = tuple(dict.fromkeys(outputs + required_outputs(denoising)))
    engine.update_stats("", f"{label} | Building BVH")
    try:
        image = sr.render(synced.scene, camera, progress=progress, outputs=outputs, **options)
    except sr.RenderCancelled:
        raise Cancelled() from None
    if denoising is not None:
        engine.update_stats("", f"{label} | Denoising")
        image.rgba = denoise(image, denoising)
    write_result(engine, camera, image, depsgraph.view_layer, film_transparent=scene.render.film_transparent)
    engine.update_stats("", f"{label} | {image.stats['seconds']:.2f} s")


def blender_depth(camera, depth: np.ndarray) -> np.ndarray:
    """The engine's distance along the ray -> Blender's Z, the distance along the view axis (1e10 if empty)."""
    z = depth.astype(np.float32, copy=True)
    if camera.projection == "perspective":
        z *= view_axis_cosines(camera)
    z[~np.isfinite(z)] = EMPTY_DEPTH
    return z


def view_axis_cosines(camera) -> np.ndarray:
    """(H,W) cosine between each pixel-centre ray and the view axis, as Camera.pixel_rays defines the rays."""
    half_x, half_y = camera.image_plane_half_extent()
    shift_scale = 2 * max(half_x, half_y)
    px = (2 * (np.arange(camera.width) + 0.5) / camera.width - 1) * half_x + camera.shift_x * shift_scale
    py = (1 - 2 * (np.arange(camera.height) + 0.5) / camera.height) * half_y + camera.shift_y * shift_scale
    return (1 / np.sqrt(px[None, :] ** 2 + py[:, None] ** 2 + 1)).astype(np.float32)


def render_passes(camera, image, film_transparent: bool = True) -> dict:
    """{pass name: (H,W[,C]) float32, rows top-down} of an engine image, in Blender's conventions."""
    conversions = {"Depth": lambda depth: blender_depth(camera, depth), PASS_ALPHA: lambda rgba: rgba[..., 3]}
    passes = {}
    for name, output in PASS_OUTPUTS.items():
        pixels = getattr(image, output)
        if pixels is not None:  # None: an output not rendered
            passes[name] = conversions[name](pixels) if name in conversions else pixels
    gaussians, surfaces = (passes.get(name) for name in MASK_PASSES)
    if not film_transparent and gaussians is not None and surfaces is not None:
        # The camera sees the world, so the Combined's alpha is 1: the coverage from the masks (exact per
        # sample: a ray that reaches a surface covers its sample, one that does not covers the Gaussians' alpha).
        passes[PASS_ALPHA] = surfaces + (1 - surfaces) * gaussians
    return passes


def write_result(engine, camera, image, view_layer, film_transparent: bool = True) -> None:
    """Delivers the passes of `image` into the engine's result (rows bottom-up, flat float32)."""
    width, height = camera.width, camera.height
    for name, channels, ids, _kind in extra_passes(view_layer):
        engine.add_pass(name, channels, ids, layer=view_layer.name)
    result = engine.begin_result(0, 0, width, height, layer=view_layer.name)
    try:
        layer = result.layers[0]
        passes = render_passes(camera, image, film_transparent)
        for render_pass in layer.passes:
            pixels = passes.get(render_pass.name)
            if pixels is not None:
                render_pass.rect.foreach_set(np.ascontiguousarray(pixels[::-1], dtype=np.float32).reshape(-1))
    finally:
        engine.end_result(result)


def compatible_panels():
    """Blender's own panels that apply to this engine (format, output, camera lens, colour management...)."""
    excluded = {"VIEWLAYER_PT_filter", "VIEWLAYER_PT_layer_passes"}
    for panel in bpy.types.Panel.__subclasses__():
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if engines is not None and "BLENDER_RENDER" in engines and panel.__name__ not in excluded:
            yield panel


def register() -> None:
    bpy.utils.register_class(SplatrayRenderEngine)
    for panel in compatible_panels():
        panel.COMPAT_ENGINES.add(SplatrayRenderEngine.bl_idname)


def unregister() -> None:
    for panel in compatible_panels():
        panel.COMPAT_ENGINES.discard(SplatrayRenderEngine.bl_idname)
    bpy.utils.unregister_class(SplatrayRenderEngine)
