"""Blender's camera and frame (resolution, percentage, render border) as the splatray.Camera of the pixels
rendered."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameWindow:
    """The pixels of the full frame that are rendered: all of it, or the render border (Blender's rounding)."""
    full_width: int
    full_height: int
    x0: int
    y0: int  # from the bottom, as in Blender
    width: int
    height: int


def frame_window(render) -> FrameWindow:
    full_w = max(1, int(render.resolution_x * render.resolution_percentage / 100))
    full_h = max(1, int(render.resolution_y * render.resolution_percentage / 100))
    if not render.use_border:
        return FrameWindow(full_w, full_h, 0, 0, full_w, full_h)
    x0, x1 = int(render.border_min_x * full_w), int(render.border_max_x * full_w)
    y0, y1 = int(render.border_min_y * full_h), int(render.border_max_y * full_h)
    if x1 - x0 < 1 or y1 - y0 < 1:
        return FrameWindow(full_w, full_h, 0, 0, full_w, full_h)
    return FrameWindow(full_w, full_h, x0, y0, x1 - x0, y1 - y0)


def sync_camera(camera_object, render, window: FrameWindow, warn=None):
    """The splatray.Camera that renders `window` of the frame seen by Blender's camera object.

    Follows Blender's view plane (BKE_camera_params_compute_viewplane): sensor fit, lens shift in units of the
    fitted dimension, orthographic scale, clip range, and depth of field (aperture radius = lens / (2 f-stop)).
    """
    import splatray as sr

    if camera_object is None:
        raise ValueError("the scene has no camera")
    data = camera_object.data
    if data.type == "PANO":
        raise ValueError(f"camera '{camera_object.name}': panoramic cameras are not supported")
    if warn and render.pixel_aspect_x != render.pixel_aspect_y:
        warn("non-square pixel aspect is ignored")
    w, h = window.full_width, window.full_height
    fit = data.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if w >= h else "VERTICAL"
        sensor = data.sensor_width
    else:
        sensor = data.sensor_width if fit == "HORIZONTAL" else data.sensor_height
    # Half extents of the full frame at distance 1 (perspective) or in metres (orthographic).
    size = data.ortho_scale if data.type == "ORTHO" else sensor / data.lens
    if fit == "HORIZONTAL":
        half_x = size / 2
        half_y = half_x * h / w
        fitted = 2 * half_x
    else:
        half_y = size / 2
        half_x = half_y * w / h
        fitted = 2 * half_y
    centre_x, centre_y = data.shift_x * fitted, data.shift_y * fitted
    # The window's extent and centre inside the full frame (y from the bottom).
    sub_half_x, sub_half_y = half_x * window.width / w, half_y * window.height / h
    centre_x += -half_x + 2 * half_x * (window.x0 + window.width / 2) / w
    centre_y += -half_y + 2 * half_y * (window.y0 + window.height / 2) / h
    larger = 2 * max(sub_half_x, sub_half_y)
    options = dict(shift_x=centre_x / larger, shift_y=centre_y / larger,
                   clip_start=float(data.clip_start), clip_end=float(data.clip_end))
    if data.dof.use_dof and data.dof.aperture_fstop > 0:
        options["aperture_radius"] = (data.lens / 1000) / (2 * data.dof.aperture_fstop)
        options["focus_distance"] = max(_focus_distance(camera_object), 1e-6)
    matrix = _camera_matrix(camera_object)
    if data.type == "ORTHO":
        return sr.Camera(matrix, window.width, window.height, projection="orthographic",
                         ortho_width=2 * sub_half_x, **options)
    return sr.Camera(matrix, window.width, window.height, fov_x_deg=math.degrees(2 * math.atan(sub_half_x)),
                     **options)


def _camera_matrix(camera_object) -> np.ndarray:
    """Camera-to-world without scale (Blender's cameras ignore the object's scale)."""
    m = np.array(camera_object.matrix_world, dtype=np.float64)
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
    return m


def _focus_distance(camera_object) -> float:
    dof = camera_object.data.dof
    if dof.focus_object is None:
        return float(dof.focus_distance)
    m = np.array(camera_object.matrix_world, dtype=np.float64)
    target = np.array(dof.focus_object.matrix_world.translation, dtype=np.float64)
    axis = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    return float(abs(np.dot(target - m[:3, 3], axis)))
