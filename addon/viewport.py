"""Viewport rendering (Rendered shading): progressive, low resolution first, in a worker thread.

view_update re-syncs the scene and restarts: clouds and meshes are cached, and when only objects' matrices changed
the scene of the last sync is kept and its instances moved, so the render rebuilds only the BVH's top level; view_draw restarts when the view or the
region size changed and draws the latest finished level. Levels render at 1/8, 1/4, 1/2 and full resolution;
the engine releases the GIL while it traces, so the interface stays responsive, and a restart cancels the running
level through the render's progress callback. The gpu module is imported here only (drawing needs a window).
"""

from __future__ import annotations

import threading

import numpy as np

from . import sync

LEVELS = (8, 4, 2, 1)


def view_camera(region_data, width: int, height: int, clip_start: float, clip_end: float):
    """The splatray.Camera of a 3D viewport region, from its view and projection (window) matrices.

    The window matrix holds the frustum exactly, in every view mode (perspective, orthographic, camera view with
    zoom and offset): half extents are 1/P[0][0], 1/P[1][1] (at distance 1, or in metres when orthographic) and
    the frustum's centre follows from P[0][2] (perspective) or P[0][3] (orthographic).
    """
    import splatray as sr

    projection = np.array(region_data.window_matrix, dtype=np.float64)
    camera_to_world = np.linalg.inv(np.array(region_data.view_matrix, dtype=np.float64))
    half_x, half_y = 1 / projection[0, 0], 1 / projection[1, 1]
    if region_data.is_perspective:
        centre_x, centre_y = projection[0, 2] * half_x, projection[1, 2] * half_y
    else:
        centre_x, centre_y = -projection[0, 3] * half_x, -projection[1, 3] * half_y
    larger = 2 * max(half_x, half_y)
    options = dict(shift_x=centre_x / larger, shift_y=centre_y / larger, clip_start=max(0.0, clip_start),
                   clip_end=max(clip_end, clip_start + 1e-6))
    if region_data.is_perspective:
        return sr.Camera(camera_to_world, width, height, fov_x_deg=float(np.degrees(2 * np.arctan(half_x))),
                         **options)
    return sr.Camera(camera_to_world, width, height, projection="orthographic", ortho_width=2 * half_x, **options)


class ProgressiveRender:
    """Renders levels of one (scene, camera) in a thread; `latest` is the best finished image (rgba, level)."""

    def __init__(self, scene, camera, settings: dict) -> None:
        self.scene, self.camera, self.settings = scene, camera, settings
        self.latest: tuple[np.ndarray, int] | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="splatray-viewport", daemon=True)
        self._thread.start()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def stop(self, wait: bool = True) -> None:
        self._stop.set()
        if wait:
            self._thread.join()

    def _run(self) -> None:
        import splatray as sr
        try:
            for level in LEVELS:
                camera = self.camera.with_resolution(max(1, self.camera.width // level),
                                                     max(1, self.camera.height // level))
                image = sr.render(self.scene, camera, progress=lambda _f: not self._stop.is_set(), **self.settings)
                self.latest = (np.ascontiguousarray(image.rgba[::-1]), level)
        except sr.RenderCancelled:
            pass
        except Exception as error:  # noqa: BLE001 - shown in the viewport header instead of crashing the UI
            self.error = str(error)


class ViewportRender:
    """The state of one viewport: the synced scene, the running progressive render, the texture drawn."""

    def __init__(self, engine) -> None:
        self.engine = engine
        self.synced = None
        self.job: ProgressiveRender | None = None
        self._key = None
        self._texture = None
        self._texture_source = None

    def stop(self) -> None:
        if self.job is not None:
            self.job.stop()
            self.job = None

    def update(self, context, depsgraph) -> None:
        sync.invalidate_updates(depsgraph)
        self.stop()
        try:
            self.synced = sync.SceneSync().sync(depsgraph, previous=self.synced)
        except Exception as error:  # noqa: BLE001
            self.synced = None
            self.engine.update_stats("", f"Splatray: {error}")
        self._key = None

    def draw(self, context, depsgraph) -> None:
        import gpu
        from gpu_extras.presets import draw_texture_2d

        if self.synced is None:
            return
        region, space = context.region, context.space_data
        scene = depsgraph.scene
        key = (region.width, region.height, tuple(map(tuple, context.region_data.view_matrix)),
               tuple(map(tuple, context.region_data.window_matrix)))
        if key != self._key:
            self.stop()
            self._key = key
            camera = view_camera(context.region_data, region.width, region.height, space.clip_start, space.clip_end)
            settings = scene.splatray.engine_settings(preview=True, film_transparent=scene.render.film_transparent)
            self.job = ProgressiveRender(self.synced.scene, camera, settings)
        job = self.job
        if job.error:
            self.engine.update_stats("", f"Splatray: {job.error}")
        if job.latest is not None and job.latest is not self._texture_source:
            rgba, _level = job.latest
            h, w = rgba.shape[:2]
            try:  # numpy arrays are buffers; older gpu modules want a sequence
                buffer = gpu.types.Buffer("FLOAT", w * h * 4, rgba.reshape(-1))
            except TypeError:
                buffer = gpu.types.Buffer("FLOAT", w * h * 4, rgba.reshape(-1).tolist())
            self._texture = gpu.types.GPUTexture((w, h), format="RGBA16F", data=buffer)
            self._texture_source = job.latest
        if self._texture is not None:
            gpu.state.blend_set("ALPHA_PREMULT")
            self.engine.bind_display_space_shader(scene)
            draw_texture_2d(self._texture, (0, 0), region.width, region.height)
            self.engine.unbind_display_space_shader()
            gpu.state.blend_set("NONE")
        if not job.done or job.latest is not self._texture_source:
            self.engine.tag_redraw()
