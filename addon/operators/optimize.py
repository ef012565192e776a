"""Optimize (train) a Gaussian scene from a dataset folder in the background, and import the result.

`bpy.ops.splatray.optimize(data=..., out=...)` starts the engine's own trainer, `python -m splatray train DATA
--out OUT --progress json`, as a subprocess of the Python that runs Blender (`sys.executable`: in module mode
`bpy.app.binary_path` is empty), with that Python's import path, so the child finds the splatray wheel the
extension installed. Blender is never blocked: a reader thread collects the child's output lines, and a
bpy.app.timers function (`tick`) parses them every TICK seconds, updates the job's progress (drawn by the
Optimize panel) and, when the run ends, imports OUT/point_cloud.ply as a Gaussian object with the importer's
own code (in the dataset's axes: NeRF-synthetic and instant-ngp worlds are Blender's, COLMAP's is converted).
A capture without poses (a folder of photos, a video) is solved by the trainer first (COLMAP, with progress per
stage); its cameras then come in too, as Blender camera objects in a collection of their own.
File > Import > Photos as Gaussian Splats starts the same job from a file browser.

Cancel (`splatray.optimize_cancel`) sends SIGTERM: the trainer finishes its step, writes its checkpoint and exits
(a later run with Resume continues); a child that has not exited KILL_AFTER seconds later is killed and any
temporary file it left is removed. Nothing half-written remains: the trainer writes every file atomically.

Background mode (`blender -b`, bpy as a module) runs no timers: pass wait=True to block until the run ends, or
call `tick()` yourself.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from splatray.train.cli import training_arguments

from .. import gaussian_object as go
from ..properties import DATASET_PROPERTY, SplatrayTrainingOptions, training_property

TICK = 0.25          # seconds between two polls of the running job
KILL_AFTER = 10.0    # seconds a cancelled trainer gets to checkpoint and exit before it is killed
LOG_LINES = 200      # the child's non-progress output kept for error messages


def splatray_command(data: str, out: str, options: dict, resume: bool = False) -> list[str]:
    """The trainer's command line: `options` ({training option: value}, TRAIN_OPTIONS' names) as its flags."""
    # -P (Python 3.11+): the working directory is not put on the path, so no folder there can shadow splatray.
    safe_path = ["-P"] if sys.version_info >= (3, 11) else []
    return [sys.executable, *safe_path, "-m", "splatray", "train", data, "--out", out, "--progress", "json",
            *training_arguments(options), *(["--resume"] if resume else [])]


def child_environment() -> dict:
    """This process's environment with its import path first on PYTHONPATH (the extension's wheels, Blender's
    bundled modules), so `python -m splatray` in the child imports what Blender imports."""
    import splatray
    paths = [os.path.dirname(os.path.dirname(os.path.abspath(splatray.__file__)))]
    paths += [p for p in sys.path if p and os.path.isdir(p) and p not in paths]
    environment = dict(os.environ)
    if environment.get("PYTHONPATH"):
        paths.append(environment["PYTHONPATH"])
    environment["PYTHONPATH"] = os.pathsep.join(paths)
    environment["PYTHONUNBUFFERED"] = "1"
    return environment


class OptimizeJob:
    """One trainer subprocess: its progress, parsed from the JSON lines it prints, and its outcome.

    state: RUNNING, CANCELLING, then FINISHED (result imported when import_result), CANCELLED or FAILED.
    """

    def __init__(self, data: str, out: str, options: dict, name: str, scene_name: str, import_result: bool = True,
                 resume: bool = False):
        self.data, self.out, self.name, self.scene_name = data, out, name, scene_name
        self.import_result = import_result
        self.command = splatray_command(data, out, options, resume)
        self.state, self.stage, self.error = "RUNNING", "starting", ""
        self.progress, self.iteration, self.iterations = 0.0, 0, 0
        self.done = self.total = 0  # of the solve's stage in progress
        self.psnr = self.loss = None
        self.gaussians, self.axes, self.ply = 0, "BLENDER", None
        self.cameras: str | None = None   # the solved capture's COLMAP folder, whose cameras are imported
        self.object_name: str | None = None
        self.camera_names: list[str] = []
        self.log: list[str] = []
        self.reported = False  # the outcome was printed
        self.started = time.monotonic()
        self._cancelled_at: float | None = None
        self._killed = False
        self._lines: queue.Queue = queue.Queue()
        self.process = subprocess.Popen(self.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, env=child_environment(), text=True,
                                        errors="replace", bufsize=1)
        try:  # a gentler priority keeps Blender's own threads responsive (POSIX; lowering needs no rights)
            os.setpriority(os.PRIO_PROCESS, self.process.pid, 10)
        except (AttributeError, OSError):
            pass
        self._reader = threading.Thread(target=self._read, name="splatray-optimize-reader", daemon=True)
        self._reader.start()

    # --- the child's output -----------------------------------------------------------------------------

    def _read(self) -> None:
        for line in self.process.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)  # end of output

    def _handle(self, line: str) -> None:
        event = None
        if line.startswith("{"):
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                event = None
        if not isinstance(event, dict) or "event" not in event:
            if line.strip():
                self.log = (self.log + [line])[-LOG_LINES:]
            return
        kind = event["event"]
        if kind == "start":
            self.stage, self.axes = "training", event.get("axes", self.axes)
            self.iteration, self.iterations = event.get("iteration", 0), event.get("iterations", 0)
            self.gaussians = event.get("gaussians", 0)
        elif kind == "step":
            self.iteration, self.iterations = event["iteration"], event["iterations"]
            self.loss, self.psnr, self.gaussians = event.get("loss"), event.get("psnr"), event.get("gaussians", 0)
            fraction = self.iteration / max(self.iterations, 1)
            if event.get("max_seconds"):
                fraction = max(fraction, event.get("seconds", 0) / event["max_seconds"])
            self.progress = max(self.progress, min(1.0, fraction))
        elif kind == "stage":
            self.stage = event.get("stage", self.stage)
            if self.stage in ("saving", "evaluating"):
                self.progress = 1.0
        elif kind == "progress":  # a stage of the solve: frames, images, features, matching, mapping, ...
            self.stage, self.done, self.total = event.get("stage", self.stage), event.get("done", 0), event.get("total", 0)
            self.progress = self.done / max(self.total, 1)
        elif kind == "done":
            self.ply, self.axes, self.stage = event.get("ply"), event.get("axes", self.axes), "done"
            self.cameras = event.get("cameras")
            self.psnr, self.gaussians = event.get("psnr", self.psnr), event.get("gaussians", self.gaussians)

    # --- control ----------------------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self.state in ("RUNNING", "CANCELLING")

    def cancel(self) -> None:
        """Asks the trainer to stop (SIGTERM: it checkpoints after its current step and exits)."""
        if self.running and self.process.poll() is None:
            self.state, self._cancelled_at = "CANCELLING", time.monotonic()
            self.process.terminate()

    def _drain(self) -> None:
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                return
            if line is not None:
                self._handle(line)

    def poll(self) -> bool:
        """Reads what the child printed and settles its outcome once it has exited; True while it runs."""
        self._drain()
        if not self.running:
            return False
        if self.process.poll() is None:
            if self.state == "CANCELLING" and time.monotonic() - self._cancelled_at > KILL_AFTER:
                self.process.kill()
                self._killed = True
            return True
        self._reader.join(timeout=2.0)  # the lines printed just before the exit
        self._drain()
        return self._settle()

    def _settle(self) -> bool:
        code = self.process.wait()
        if self.state == "CANCELLING":
            self.state, self.stage = "CANCELLED", "cancelled"
            if self._killed:
                remove_temporary_files(self.out)
        elif code == 0 and self.ply and os.path.isfile(self.ply):
            self.state = "FINISHED"
            if self.import_result:
                try:
                    self.object_name = import_trained_ply(self.ply, self.axes, self.name, self.scene_name).name
                    if self.cameras:
                        self.camera_names = [c.name for c in import_colmap_cameras(self.cameras, self.name,
                                                                                    self.scene_name)]
                except (ValueError, OSError) as error:
                    self.state, self.error = "FAILED", f"the result could not be imported: {error}"
        else:
            self.state = "FAILED"
            errors = [line for line in self.log if "error" in line.lower()]
            self.error = (errors or self.log or [f"the trainer exited with status {code}"])[-1]
            if self.error.startswith("splatray: error: "):
                self.error = self.error[len("splatray: error: "):]
        return False

    def wait(self, timeout: float | None = None) -> bool:
        """Blocks (polling) until the job ends or `timeout` seconds pass; True when it has ended."""
        start = time.monotonic()
        while self.poll():
            if timeout is not None and time.monotonic() - start > timeout:
                return False
            time.sleep(0.05)
        return True

    def status_text(self) -> str:
        if self.state == "FAILED":
            return f"Failed: {self.error}"
        if self.state == "CANCELLED":
            kept = os.path.isfile(os.path.join(self.out, "checkpoint.npz"))
            return "Cancelled" + (" (the checkpoint is kept: Resume continues)" if kept else "")
        if self.state == "FINISHED":
            return f"Done: {self.gaussians:,} Gaussians" + (f", held-out PSNR {self.psnr:.2f} dB" if self.psnr else "")
        if self.state == "CANCELLING":
            return "Cancelling..."
        if self.stage == "training" and self.iterations:
            text = f"Iteration {self.iteration:,} / {self.iterations:,}, {self.gaussians:,} Gaussians"
            return text + (f", PSNR {self.psnr:.1f} dB" if self.psnr is not None else "")
        if self.total > 1:
            return f"{self.stage.capitalize()} {self.done:,} / {self.total:,}"
        return self.stage.capitalize() + "..."


def remove_temporary_files(out: str) -> None:
    """The atomic writer's temporary files (.NAME.XXXX.tmp) that a killed trainer left in `out`."""
    for path in Path(out).glob(".*.tmp"):
        path.unlink(missing_ok=True)


def import_trained_ply(ply: str, axes: str, name: str, scene_name: str):
    """The trained PLY as a Gaussian object, linked into the scene the job was started from."""
    data = go.import_file(ply, axes, name=name)
    scene = bpy.data.scenes.get(scene_name) or bpy.context.scene
    obj = go.new_gaussian_object(data, scene.collection)  # shown as imported clouds are
    view_layer = getattr(bpy.context, "view_layer", None)
    if view_layer is not None and bpy.context.scene == scene:
        for other in view_layer.objects.selected:
            other.select_set(False)
        try:
            obj.select_set(True, view_layer=view_layer)
        except RuntimeError:  # not in this view layer (an excluded collection)
            return obj
        view_layer.objects.active = obj
    return obj


def import_colmap_cameras(folder: str, name: str, scene_name: str) -> list:
    """The cameras of the COLMAP dataset `folder` as Blender camera objects (ideal pinholes: the focal length,
    principal point as lens shift; the lens's distortion left out), in a new collection "<name> cameras", in
    Blender's axes as the imported cloud is."""
    from mathutils import Matrix
    from splatray.datasets.colmap import camera_to_world, colmap_model_folder, lens_of, read_model
    from splatray.transform import RDF_TO_BLENDER

    model = colmap_model_folder(Path(folder))
    if model is None:
        raise ValueError(f"{folder}: no COLMAP model to take the cameras from")
    cameras, images, _, _, files = read_model(model)
    scene = bpy.data.scenes.get(scene_name) or bpy.context.scene
    collection = bpy.data.collections.new(f"{name} cameras")
    scene.collection.children.link(collection)
    objects = []
    for image in sorted(images, key=lambda record: record.name):
        lens = lens_of(cameras[image.camera_id], files["cameras"])
        data = bpy.data.cameras.new(image.name)
        side = max(lens.width, lens.height)
        data.sensor_fit = "AUTO"  # the sensor spans the larger image side
        data.lens_unit = "FOV"
        data.angle = 2 * math.atan(side / (2 * (lens.fx if lens.width >= lens.height else lens.fy)))
        data.shift_x, data.shift_y = (lens.width / 2 - lens.cx) / side, (lens.cy - lens.height / 2) / side
        obj = bpy.data.objects.new(image.name, data)
        obj.matrix_world = Matrix((np.asarray(RDF_TO_BLENDER) @ camera_to_world(image)).tolist())
        collection.objects.link(obj)
        objects.append(obj)
    if scene.camera is None and objects:
        scene.camera = objects[0]
    return objects


# --- the one job, and the timer that drives it ----------------------------------------------------------------

JOB: OptimizeJob | None = None


def current_job() -> OptimizeJob | None:
    return JOB


def _redraw() -> None:
    wm = getattr(bpy.context, "window_manager", None)
    for window in (wm.windows if wm else ()):
        for area in window.screen.areas:
            area.tag_redraw()


def tick():
    """The timer function: polls the job; returns the delay to the next call, None when the job has ended."""
    job = JOB
    if job is None:
        return None
    running = job.poll()
    _redraw()
    if not running:
        if not job.reported:
            job.reported = True
            print(f"Splatray optimize: {job.status_text()}")
        return None
    return TICK


def _stop_at_exit() -> None:
    if JOB is not None and JOB.process.poll() is None:
        JOB.process.terminate()


atexit.register(_stop_at_exit)


def default_output(data: str) -> str:
    """Beside the saved .blend (splatray_<dataset>), else in the system's temporary folder."""
    name = Path(data).name or "dataset"
    if bpy.data.filepath:
        return str(Path(bpy.path.abspath("//")) / f"splatray_{name}")
    return str(Path(tempfile.gettempdir()) / "splatray" / name)


class _TrainingJob(SplatrayTrainingOptions):
    """The training options (the Optimize panel's own set) and the job an operator starts with them."""

    import_result: BoolProperty(name="Import Result", default=True)
    wait: BoolProperty(name="Wait", default=False, options={"SKIP_SAVE"},
                       description="Block until the run ends (scripts and background mode, which run no timers)")

    def start(self, context, data: str):
        """Starts the trainer on `data` (a dataset folder, a folder of photos or a video)."""
        global JOB
        from splatray.datasets import detect_format

        if JOB is not None and JOB.running:
            self.report({"ERROR"}, "Splatray optimize: a run is already in progress (cancel it first)")
            return {"CANCELLED"}
        if not data:
            self.report({"ERROR"}, "Splatray optimize: no dataset folder given")
            return {"CANCELLED"}
        try:
            kind = detect_format(data)
        except ValueError as error:
            self.report({"ERROR"}, f"Splatray optimize: {error}")
            return {"CANCELLED"}
        out = bpy.path.abspath(self.out).rstrip("/\\") if self.out else default_output(data)
        if self.resume and not os.path.isfile(os.path.join(out, "checkpoint.npz")):
            self.report({"ERROR"}, f"Splatray optimize: {out}: no checkpoint.npz to resume from")
            return {"CANCELLED"}
        try:
            JOB = OptimizeJob(data, out, self.training_options(), Path(data).stem, context.scene.name,
                              self.import_result, self.resume)
        except OSError as error:
            self.report({"ERROR"}, f"Splatray optimize: cannot start {sys.executable}: {error}")
            return {"CANCELLED"}
        if self.wait:
            JOB.wait()
            if JOB.state == "FAILED":
                self.report({"ERROR"}, f"Splatray optimize failed: {JOB.error}")
                return {"CANCELLED"}
            self.report({"INFO"}, f"Splatray optimize: {JOB.status_text()}")
            return {"FINISHED"}
        if not bpy.app.timers.is_registered(tick):
            bpy.app.timers.register(tick, first_interval=TICK)
        solving = " (the poses first)" if kind in ("photos", "video") else ""
        self.report({"INFO"}, f"Splatray optimize: training{solving} in the background into {out}")
        return {"FINISHED"}


class SPLATRAY_OT_optimize(_TrainingJob, bpy.types.Operator):
    """Train a Gaussian scene in the background from a dataset folder (NeRF-synthetic, instant-ngp or COLMAP),
    or from a folder of photos or a video (their poses solved first), and import the result when it finishes"""

    bl_idname = "splatray.optimize"
    bl_label = "Optimize Gaussians"
    bl_options = {"REGISTER"}

    data: DATASET_PROPERTY

    @classmethod
    def poll(cls, context):
        return JOB is None or not JOB.running

    def execute(self, context):
        return self.start(context, bpy.path.abspath(self.data).rstrip("/\\") if self.data else "")


VIDEO_GLOB = ";".join(f"*{suffix}" for suffix in (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm"))


class SPLATRAY_OT_import_photos(_TrainingJob, bpy.types.Operator, ImportHelper):
    """Gaussian splats from a folder of photos or a video: COLMAP solves the cameras, the trainer fits the
    Gaussians, in the background; the cameras and the splats are imported when it finishes"""

    bl_idname = "splatray.import_photos"
    bl_label = "Import Photos as Gaussian Splats"
    bl_options = {"REGISTER"}

    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})
    filter_glob: StringProperty(default=VIDEO_GLOB, options={"HIDDEN"})
    max_minutes: training_property("max_minutes", default=10.0)  # a capture of photos: a limit by default

    @classmethod
    def poll(cls, context):
        return JOB is None or not JOB.running

    def execute(self, context):
        # A video file chosen in the browser, else the folder it shows (the photos).
        video = bpy.path.abspath(self.filepath) if self.filepath else ""
        source = video if os.path.isfile(video) else bpy.path.abspath(self.directory).rstrip("/\\")
        return self.start(context, source)


class SPLATRAY_OT_optimize_cancel(bpy.types.Operator):
    """Stop the background optimization (its checkpoint is kept, so Resume continues)"""

    bl_idname = "splatray.optimize_cancel"
    bl_label = "Cancel Optimization"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return JOB is not None and JOB.running

    def execute(self, context):
        JOB.cancel()
        self.report({"INFO"}, "Splatray optimize: cancelling (the trainer checkpoints and stops)")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(SPLATRAY_OT_import_photos.bl_idname, text="Photos as Gaussian Splats (folder, video)")


CLASSES = (SPLATRAY_OT_optimize, SPLATRAY_OT_import_photos, SPLATRAY_OT_optimize_cancel)


register_classes, unregister_classes = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister() -> None:
    global JOB
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
    if JOB is not None and JOB.running:
        JOB.cancel()
        if not JOB.wait(timeout=KILL_AFTER):
            JOB.process.kill()
            JOB._killed = True
            JOB.wait(timeout=5)
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    unregister_classes()
