"""sr.render(): one entry point for every render method, over a cloud or a Scene."""

from __future__ import annotations

import threading
import time
from dataclasses import field, make_dataclass
from typing import NamedTuple

import numpy as np

from . import _core
from .camera import Camera
from .cloud import GaussianCloud
from .scene import Scene
from .settings import METHODS, SH_VIEWS, RenderSettings  # noqa: F401 (re-exported)


class RenderCancelled(Exception):
    """The progress callback asked the render to stop."""


class Output(NamedTuple):
    """One row of the engine's table of named outputs (native/src/render/outputs.h)."""

    name: str
    channels: int
    dtype: np.dtype     # float32, or int32 for a count
    empty: float        # a pixel's value before (or without) samples
    description: str

    def new_array(self, height: int, width: int) -> np.ndarray:
        shape = (height, width) if self.channels == 1 else (height, width, self.channels)
        return np.full(shape, self.empty, self.dtype)


OUTPUTS: dict[str, Output] = {row[0]: Output(row[0], row[1], np.dtype(row[2]), row[3], row[4])
                              for row in _core.OUTPUTS}


def _alpha(image) -> np.ndarray:
    return image.rgba[..., 3]


Image = make_dataclass(
    "Image",
    [(name, "np.ndarray | None", field(default=None, metadata={"output": output})) for name, output in OUTPUTS.items()]
    + [("stats", dict, field(default_factory=dict))],
    namespace={"alpha": property(_alpha), "__module__": __name__,
               "__doc__": "The named outputs of a render (OUTPUTS: (H,W[,C]) arrays, rows top-down; None where not "
                          "asked for) and its stats."})


def _check_outputs(outputs) -> tuple[str, ...]:
    names = (outputs,) if isinstance(outputs, str) else tuple(outputs)
    unknown = [name for name in names if name not in OUTPUTS]
    if unknown or not names:
        raise ValueError(f"render: outputs {unknown or '()'} are not among {tuple(OUTPUTS)}")
    return names


def render(target: GaussianCloud | Scene, camera: Camera, method: str = "kbuffer", progress=None,
           outputs=tuple(OUTPUTS), **settings) -> Image:
    """Renders a cloud or a Scene through `camera` into the named `outputs` (OUTPUTS; only those are computed).

    progress: optional callable(fraction_done), called with 0 before the engine starts, then about 20 times a second
    from the calling thread while the engine renders in another, and last with the fraction done at the end;
    returning False cancels the render (RenderCancelled is raised), as does a KeyboardInterrupt.
    Settings: see RenderSettings.
    """
    options = RenderSettings(method=method, **settings)
    names = _check_outputs(outputs)
    if isinstance(target, GaussianCloud):
        scene = Scene()
        scene.add_cloud(target)
    elif isinstance(target, Scene):
        scene = target
    else:
        raise TypeError(f"render: expected a GaussianCloud or a Scene, got {type(target).__name__}")
    native_camera, native_settings = camera.native(), options.native()
    start = time.perf_counter()
    native_scene = scene.prepare(options)
    built = time.perf_counter()

    arrays = {name: OUTPUTS[name].new_array(camera.height, camera.width) for name in names}
    control = _core.RenderControl()
    stats = _run(lambda: _core.render_tiles(native_scene, native_camera, native_settings, arrays, 0,
                                            native_camera.tile_count, control), control, progress)
    done = time.perf_counter()
    return Image(**arrays, stats=dict(stats, seconds=done - built, build_seconds=built - start,
                                      gaussians=scene.gaussian_count, method=method))


PROGRESS_INTERVAL = 0.05  # seconds between two calls of the progress callback


def _run(render_tiles, control, progress) -> dict:
    """Runs render_tiles; with a progress callback, in a worker thread (the engine releases the GIL) while this
    one reports progress and passes on a cancel, which the engine sees at its next block of pixels."""
    if progress is None:
        return render_tiles()
    result: dict = {}
    finished = threading.Event()

    def work() -> None:
        try:
            result["stats"] = render_tiles()
        except BaseException as error:  # handed to the calling thread
            result["error"] = error
        finally:
            finished.set()

    if progress(0.0) is False:
        raise RenderCancelled("render cancelled before it began")
    # The worker's end is awaited on an Event, not with Thread.join(timeout): a KeyboardInterrupt inside the
    # latter can leave the thread marked as stopped while it still runs (CPython 3.11, bpo-45274's cleanup).
    threading.Thread(target=work, name="splatray-render", daemon=True).start()
    try:
        running = True
        while running:  # at least once, the last time with the fraction done at the end
            running = not finished.wait(PROGRESS_INTERVAL)
            if progress(control.progress) is False and running:
                raise RenderCancelled(f"render cancelled at {100 * control.progress:.0f}%")
    except BaseException:  # a cancel, the callback's error or a KeyboardInterrupt: stop the engine first
        control.cancel()
        finished.wait()
        result.clear()  # the engine's own error, if any, holds this frame in a reference cycle
        raise
    if "error" in result:
        raise result.pop("error")
    return result["stats"]
