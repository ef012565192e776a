"""What Dask runs on a worker before the engine is loaded there: the check of the output folder, and the tasks
that render with Blender (addon/farm.py submits them; docs/distributed.md).

A package of its own because importing `splatray` loads the engine and with it the system's TBB, which must not
come before Blender's own (bpy 5.3's libraries need a newer one): a render task imports bpy first, then the
add-on and the engine. bpy is not thread-safe (a render from a second thread after one on the main thread
crashes Blender) and Dask runs tasks on pool threads, so in a worker process every bpy call is made on one
thread of its own.
"""

from __future__ import annotations

import importlib
import os
import socket
import sys
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

_BPY_THREAD = ThreadPoolExecutor(max_workers=1, thread_name_prefix="splatray-bpy")
WRITE_PROBE = ".splatray-probe-"


def probe_folder(folder: str, marker: str) -> str | None:
    """On a worker: None if `folder` is the client's (the marker file is seen) and writable, else why not."""
    where = f"on host {socket.gethostname()}"
    if not os.path.isfile(os.path.join(folder, marker)):
        return f"does not see {folder} as the client does ({marker} is missing {where}: not shared storage?)"
    path = os.path.join(folder, f"{WRITE_PROBE}{uuid.uuid4().hex}")
    try:
        with open(path, "wb") as stream:
            stream.write(b"ok")
        os.remove(path)
    except OSError as error:
        return f"cannot write to {folder} {where}: {error.strerror or error}"
    return None


def render_chunk(root: str, *args):
    """addon.farm.render_chunk(*args) of the add-on at `root`, on this worker's bpy thread."""
    return _run(root, "render_chunk", args)


def render_slice(root: str, *args):
    """addon.farm.render_slice(*args) of the add-on at `root`, on this worker's bpy thread."""
    return _run(root, "render_slice", args)


def _inside_blender_scripts(entry: str) -> bool:
    parts = Path(entry).parts
    return "scripts" in parts and "bpy" in parts[:parts.index("scripts")]


def import_bpy(on_bpy_thread: bool = False) -> None:
    """Imports bpy (before the engine: see the module's doc), also in a process spawned by one that imported it: it
    inherits that one's sys.path, where Blender's scripts/modules folder (bpy's Python half) shadows the bpy
    module itself. on_bpy_thread: on the thread that makes a worker's bpy calls (one imported on another thread
    crashes the worker at its first render, measured under bpy 5.3)."""
    if on_bpy_thread:
        _BPY_THREAD.submit(import_bpy).result()
    elif "bpy" not in sys.modules:
        sys.path[:] = [entry for entry in sys.path if not _inside_blender_scripts(entry)]
        importlib.import_module("bpy")


def _farm(root: str):
    import_bpy()
    from splatray.blender import load_addon
    package = load_addon(Path(root))
    return importlib.import_module(f"{package.__name__}.addon.farm")


def _run(root: str, function: str, args: tuple):
    from distributed import get_worker
    worker = get_worker()  # known on the task's own thread only
    threads, address = worker.state.nthreads, worker.address
    return _BPY_THREAD.submit(lambda: getattr(_farm(root), function)(*args, threads=threads,
                                                                      worker=address)).result()
