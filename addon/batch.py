"""Headless rendering of .blend files through the Splatray engine, for users of the bpy module.

Started by `python -m splatray.blender render scene.blend --frames 1-10 --out DIR` (native/splatray/blender.py
finds this add-on and calls main()). Users of the Blender executable run `blender -b scene.blend -E SPLATRAY -f 1`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from pathlib import Path

import bpy

FORMATS = {"EXR": ("OPEN_EXR_MULTILAYER", "MULTI_LAYER_IMAGE"), "PNG": ("PNG", "IMAGE"), "JPEG": ("JPEG", "IMAGE"),
           "TIFF": ("TIFF", "IMAGE")}


def parse_frames(text: str) -> list[int]:
    """'1-10', '3', '1,4,7-9' -> the frame numbers, in order, without repeats."""
    frames: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                split = part.index("-", 1)
                first, last = int(part[:split]), int(part[split + 1:])
                if last < first:
                    raise ValueError
                frames.extend(range(first, last + 1))
            else:
                frames.append(int(part))
        except ValueError:
            raise ValueError(f"--frames: '{part}' is not a frame or a range like 1-10") from None
    if not frames:
        raise ValueError("--frames: no frame given")
    return list(dict.fromkeys(frames))


def ensure_registered() -> None:
    """Registers the add-on this module belongs to unless Blender already has the engine."""
    if not hasattr(bpy.types.Scene, "splatray"):
        package = sys.modules[__package__.rpartition(".")[0]]
        package.register()


def open_scene(blend, engine: str = "SPLATRAY", image_format: str | None = None):
    """Opens the .blend file (registering the engine) and returns its scene, set to render with `engine` into
    files of `image_format` (None: the file's output settings)."""
    if not os.path.isfile(blend):
        raise ValueError(f"{blend}: no such .blend file")
    ensure_registered()
    bpy.ops.wm.open_mainfile(filepath=os.fspath(blend))
    scene = bpy.context.scene
    if engine:
        scene.render.engine = engine
    if image_format:
        file_format, media_type = FORMATS[image_format]
        scene.render.image_settings.media_type = media_type
        scene.render.image_settings.file_format = file_format
        if image_format == "EXR":
            scene.render.image_settings.color_depth = "32"
    scene.render.use_file_extension = True
    return scene


def frame_path(out_dir, blend, frame: int, scene) -> Path:
    """Where frame `frame` of `blend` is written: OUT/<blend>_<frame>.<the format's extension>."""
    return Path(out_dir) / f"{Path(blend).stem}_{frame:04d}{scene.render.file_extension}"


def partial_path(path: Path, tag: str) -> Path:
    """The temporary name a file is written under before it is renamed to `path` (hidden, with the job's tag
    so that the job can remove what a killed worker left)."""
    return path.parent / f".{path.stem}.{tag}-{uuid.uuid4().hex[:8]}.partial{path.suffix}"


def render_still(scene, path: Path, tag: str = "local") -> None:
    """Renders the scene's current frame into `path` atomically: Blender writes a temporary file, renamed when
    complete, so no reader ever sees half a frame. Raises RuntimeError when the engine reported an error."""
    temporary = partial_path(path, tag)
    scene.render.filepath = os.fspath(temporary.with_suffix(""))  # Blender adds the extension
    try:
        bpy.ops.render.render(write_still=True)
        if not temporary.is_file():
            raise RuntimeError(f"frame {scene.frame_current}: nothing was written to {path}")
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def render_file(blend: str, frames: list[int] | None, out_dir, engine: str = "SPLATRAY",
                image_format: str | None = None, log=print, threads: int = 0, tag: str = "local") -> list[tuple]:
    """Renders `frames` (None: the current frame) of the .blend file into `out_dir` with `threads` (0: Blender's
    setting); returns [(frame, written file, seconds)].

    Raises RuntimeError when a frame fails (the engine reported an error).
    """
    scene = open_scene(blend, engine, image_format)
    frames = frames or [scene.frame_current]
    if threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    written = []
    for frame in frames:
        start = time.perf_counter()
        scene.frame_set(frame)
        path = frame_path(out_dir, blend, frame, scene)
        render_still(scene, path, tag)
        written.append((frame, path, time.perf_counter() - start))
        if log:
            log(f"frame {frame}: {path} ({written[-1][2]:.2f} s)")
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m splatray.blender",
                                     description="Render .blend files with Blender's bpy module and Splatray")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    render = commands.add_parser("render", help="render frames of a .blend file")
    render.add_argument("blend", help="the .blend file")
    render.add_argument("--frames", default=None,
                        help="frames to render: 1-10, 5 or 1,3,7-9 (default: the scene's current frame)")
    render.add_argument("--out", required=True, help="output directory (files are named <blend>_<frame>.<ext>)")
    render.add_argument("--engine", default="SPLATRAY", help="render engine (default SPLATRAY)")
    render.add_argument("--format", choices=sorted(FORMATS), default=None,
                        help="image format (default: the file's output settings; EXR is multilayer, 32-bit)")
    render.add_argument("--skip-existing", action="store_true",
                        help="leave out the frames whose file is already in --out (resumes a stopped job)")
    farm = render.add_argument_group("across machines (Dask distributed; docs/distributed.md)")
    farm.add_argument("--cluster", metavar="ADDRESS",
                      help="local:N starts N worker processes on this machine that split its cores; "
                           "tcp://host:8786 joins a running Dask scheduler")
    farm.add_argument("--chunk", type=int, default=1, help="frames per task (each task opens the .blend once)")
    farm.add_argument("--split", type=int, default=1, metavar="N",
                      help="render each frame as N tasks, merged into one image (--split-by)")
    farm.add_argument("--split-by", choices=("tiles", "samples"), default="tiles",
                      help="tiles: N horizontal bands (border renders); samples: the samples divided, each "
                           "slice with its own seed, merged by weight")
    farm.add_argument("--retries", type=int, default=2, help="reruns of a task that failed")
    args = parser.parse_args(argv)
    try:
        frames = parse_frames(args.frames) if args.frames else None
        if args.chunk < 1 or args.split < 1 or args.retries < 0:
            raise ValueError("--chunk and --split must be >= 1, --retries >= 0")
        if args.cluster:
            from . import farm as farm_module
            farm_module.render_on_cluster(args.blend, frames, args.out, args.engine, args.format, args.cluster,
                                          chunk=args.chunk, split=args.split, split_by=args.split_by,
                                          retries=args.retries, skip_existing=args.skip_existing)
        elif args.split > 1:
            raise ValueError("--split needs --cluster (local:N or a scheduler's address)")
        else:
            if args.skip_existing:
                frames = missing_frames(args.blend, frames, args.out, args.engine, args.format)
            if frames == []:
                print(f"splatray.blender: every frame is already in {args.out}")
            else:
                render_file(args.blend, frames, args.out, args.engine, args.format)
    except (ValueError, RuntimeError, OSError) as error:
        print(f"splatray.blender: error: {error}", file=sys.stderr)
        return 1
    return 0


def missing_frames(blend, frames: list[int] | None, out_dir, engine: str, image_format: str | None) -> list[int]:
    """The frames (None: the current one) whose file is not in out_dir yet."""
    scene = open_scene(blend, engine, image_format)
    frames = frames or [scene.frame_current]
    return [frame for frame in frames if not frame_path(out_dir, blend, frame, scene).is_file()]
