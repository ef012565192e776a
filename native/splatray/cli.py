"""Command line: `python -m splatray render SCENE --out image.exr|png [camera and render options]`,
`python -m splatray convert IN OUT [--sh-degree D] [format options]`, `python -m splatray info FILE`, `python -m
splatray mesh CLOUD --out mesh.glb|obj|ply [meshing options]`, `python -m splatray train DATA --out DIR`,
`python -m splatray poses PHOTOS --out DIR` and `python -m splatray sweep DATA --grid OPTION=V1,V2 --out DIR
[--cluster ...]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from .camera import Camera
from .denoise import INPUT_PASSES, PREFILTERS, QUALITIES, DenoiseSettings, denoise
from .imageio import write_image
from .io import FORMATS, SplatFileError, format_of, load, read, recorded_color_space, save
from . import meshing
from .io.formats import by_suffix, suffixes, writable
from .meshing import MESH_SUFFIXES, STAGES, MeshSettings
from .render import RenderCancelled, render
from .scene import COLOR_SPACES, Scene
from .settings import SETTINGS, add_arguments, given_values
from .train.cli import add_poses_parser, add_train_parser
from .train.sweep import add_sweep_parser


_READ_FORMATS = ", ".join(f"{f.label} {'/'.join(f.suffixes)}" for f in FORMATS)


def _add_render_parser(subparsers) -> None:
    p = subparsers.add_parser("render", help="render a splat file to an image",
                              description=f"Render a Gaussian scene file ({_READ_FORMATS}) to an EXR (linear RGBA "
                                          "+ Z) or PNG/JPEG/TIFF (sRGB) image. A PNG shows the composite the "
                                          "splats were trained to show.")
    p.add_argument("scene", help="splat file")
    p.add_argument("--out", required=True, help="output image (.exr, .png, .jpg, .tif)")
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--height", type=int, default=512)
    p.add_argument("--fov", type=float, default=50.0, help="horizontal field of view in degrees")
    p.add_argument("--eye", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="camera position (default: framed on the scene)")
    p.add_argument("--target", type=float, nargs=3, metavar=("X", "Y", "Z"), help="point looked at")
    p.add_argument("--up", type=float, nargs=3, metavar=("X", "Y", "Z"), default=(0, -1, 0),
                   help="up direction (default -Y: the 3DGS convention is y down)")
    p.add_argument("--orthographic", type=float, metavar="WIDTH", help="orthographic view this many units wide")
    p.add_argument("--aperture", type=float, default=0.0, help="lens radius for depth of field")
    p.add_argument("--focus", type=float, default=1.0, help="focus distance for depth of field")
    add_arguments(p, SETTINGS.values())  # every render setting, --name as in the engine's table
    p.add_argument("--color-space", choices=COLOR_SPACES,
                   help="what the splats' colours are: srgb (trained on photos) or linear (default: what the "
                        "trainer's eval.json beside the file records, else srgb)")
    denoising = DenoiseSettings()
    p.add_argument("--no-denoising", dest="use_denoising", action="store_false",
                   help="keep the noise (the denoiser only touches pixels that are noisy: none in a splat-only "
                        "view, unless --method stochastic)")
    p.add_argument("--denoising-input-passes", choices=INPUT_PASSES, default=denoising.input_passes)
    p.add_argument("--denoising-prefilter", choices=PREFILTERS, default=denoising.prefilter)
    p.add_argument("--denoising-quality", choices=QUALITIES, default=denoising.quality)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_render)


def _camera(args, cloud) -> Camera:
    options = dict(aperture_radius=args.aperture, focus_distance=args.focus)
    if args.eye is None:
        if args.target is not None or args.orthographic is not None:
            raise SystemExit("splatray render: --target and --orthographic need --eye")
        return Camera.framing(cloud.means, args.width, args.height, args.fov, up=args.up)
    target = args.target if args.target is not None else (0, 0, 0)
    if args.orthographic is not None:
        return Camera.orthographic(args.eye, target, args.up, args.orthographic, args.width, args.height, **options)
    return Camera.look_at(args.eye, target, args.up, args.fov, args.width, args.height, **options)


def _run_render(args) -> int:
    decoded = read(args.scene)
    cloud = decoded.cloud
    camera = _camera(args, cloud)
    settings = given_values(args, SETTINGS.values())
    with tqdm(total=100, desc=f"render {camera.width}x{camera.height}", unit="%", disable=args.quiet,
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}") as bar:
        def progress(fraction: float) -> bool:
            bar.update(100 * fraction - bar.n)
            return True
        scene = Scene()
        scene.add_cloud(cloud, color_space=args.color_space or recorded_color_space(args.scene, decoded.color_space))
        image = render(scene, camera, progress=progress, **settings)
    rgba = image.rgba
    if args.use_denoising:
        rgba = denoise(image, DenoiseSettings(args.denoising_input_passes, args.denoising_prefilter,
                                              args.denoising_quality))
    write_image(args.out, rgba, image.depth)
    s = image.stats
    print(f"{args.out}: {len(cloud)} Gaussians, {s['rays'] / s['seconds'] / 1e6:.2f} M rays/s, "
          f"{s['seconds']:.2f} s", file=sys.stderr)
    return 0


def _add_convert_parser(subparsers) -> None:
    p = subparsers.add_parser("convert", help="convert a splat file to another format",
                              description=f"Convert between splat formats, chosen by suffix. Reads: {_READ_FORMATS}. "
                                          "Writes: " + ", ".join(f"{f.label} {f.suffixes[0]} ({f.quantisation})"
                                                                 for f in writable()) + ".")
    p.add_argument("input", help="splat file (or a loose SOG folder)")
    p.add_argument("output", help="file to write; its suffix picks the format (" + ", ".join(suffixes(writable()))
                                  + "; a loose SOG is written as FOLDER/meta.json)")
    p.add_argument("--sh-degree", type=int, choices=range(4), help="keep SH bands up to this degree")
    for format_ in writable():
        for option in format_.options:
            flag = f"--{format_.name.replace('_', '-')}-{option.name.replace('_', '-')}"
            p.add_argument(flag, *filter(None, [option.alias]), type=option.type, default=option.default,
                           choices=option.choices or None, dest=f"{format_.name}.{option.name}",
                           help=f"{format_.label}: {option.help}")
    p.set_defaults(run=_run_convert)


def _run_convert(args) -> int:
    format_ = by_suffix(args.output, writable())
    if format_ is None:
        raise SplatFileError(args.output, "the name must end in one of " + ", ".join(suffixes(writable())))
    cloud = load(args.input)
    if args.sh_degree is not None and args.sh_degree < cloud.sh_degree:
        cloud = cloud.with_sh_degree(args.sh_degree)
    options = {option.name: getattr(args, f"{format_.name}.{option.name}") for option in format_.options}
    save(cloud, args.output, **options)
    print(f"{args.output}: {len(cloud):,} Gaussians, SH degree {cloud.sh_degree}, {format_.label}", file=sys.stderr)
    return 0


def _add_mesh_parser(subparsers) -> None:
    defaults = MeshSettings()
    p = subparsers.add_parser("mesh", help="turn a splat file into a textured mesh",
                              description="Find the surface of a Gaussian scene (median depths from views all around "
                                          "it, fused into a TSDF), decimate it, unwrap it (xatlas) and bake its "
                                          "texture from the splats. Writes .glb (texture inside), .obj (+ .mtl and "
                                          ".png beside it) or .ply (vertex colours).")
    p.add_argument("cloud", help="splat file")
    p.add_argument("--out", required=True, help="mesh file (" + ", ".join(MESH_SUFFIXES) + ")")
    p.add_argument("--voxel", type=float, help="voxel size of the surface, in scene units (default: the extent of "
                                               f"the cloud's bulk / --resolution)")
    p.add_argument("--resolution", type=int, default=defaults.resolution,
                   help="voxels along the longest side when --voxel is not given")
    p.add_argument("--views", type=int, default=defaults.views, help="depth renders around the cloud")
    p.add_argument("--truncation", type=float, default=defaults.truncation,
                   help="the distance field's band in voxels (wider: fuller thin parts and silhouette, rounder edges)")
    p.add_argument("--triangles", type=int, default=defaults.triangles, help="most triangles kept (at least 100)")
    p.add_argument("--texture", type=int, default=defaults.texture, help="texture size in texels (up to 16384)")
    p.add_argument("--padding", type=int, default=defaults.padding, help="texels between two charts of the atlas")
    p.add_argument("--min-component", type=float, default=defaults.min_component,
                   help="pieces smaller than this share of the largest one's area are dropped as floaters")
    p.add_argument("--color-space", choices=COLOR_SPACES,
                   help="what the splats' colours are (default: what eval.json beside the file records, else srgb)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_run_mesh)


def _run_mesh(args) -> int:
    if not args.out.lower().endswith(MESH_SUFFIXES):
        raise ValueError(f"{args.out}: the name must end in one of {', '.join(MESH_SUFFIXES)}")
    settings = MeshSettings(voxel=args.voxel, resolution=args.resolution, views=args.views,
                            truncation=args.truncation, triangles=args.triangles, texture=args.texture, padding=args.padding,
                            min_component=args.min_component)
    decoded = read(args.cloud)
    bars: dict = {}

    def progress(stage: str, fraction: float) -> bool:
        if stage not in bars:
            for bar in bars.values():
                bar.update(100 - bar.n)
                bar.close()
            bars[stage] = tqdm(total=100, desc=f"{STAGES.index(stage) + 1}/{len(STAGES)} {stage}", unit="%",
                               disable=args.quiet, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}")
        bars[stage].update(100 * fraction - bars[stage].n)
        return True

    try:
        mesh = meshing.mesh_cloud(decoded.cloud, settings,
                                  args.color_space or recorded_color_space(args.cloud, decoded.color_space), progress)
    finally:
        for bar in bars.values():
            bar.close()
    written = meshing.save_mesh(mesh, args.out)
    print(f"{', '.join(map(str, written))}: {len(mesh.faces):,} triangles, {len(mesh.vertices):,} vertices, "
          f"texture {mesh.texture.shape[1]}x{mesh.texture.shape[0]}, voxel {mesh.voxel:.4g}", file=sys.stderr)
    return 0


def _add_info_parser(subparsers) -> None:
    p = subparsers.add_parser("info", help="describe a splat file",
                              description="Format, Gaussian count, SH degree, bounds, colour space and bytes per "
                                          f"Gaussian of a splat file ({_READ_FORMATS}).")
    p.add_argument("file", help="splat file (or a loose SOG folder)")
    p.set_defaults(run=_run_info)


def _run_info(args) -> int:
    for line in describe(args.file):
        print(line)
    return 0


def describe(path) -> list[str]:
    """The lines `info` prints for a splat file."""
    decoded = read(path)
    cloud = decoded.cloud
    size = _file_bytes(path)
    low, high = (cloud.means.min(0), cloud.means.max(0)) if len(cloud) else ((0, 0, 0), (0, 0, 0))
    per_gaussian = f"{size / len(cloud):.2f}" if len(cloud) else "-"
    return [f"file:         {path}",
            f"format:       {format_of(path).label}",
            f"Gaussians:    {len(cloud):,}",
            f"SH degree:    {cloud.sh_degree}",
            "bounds:       " + " .. ".join("(" + ", ".join(f"{v:.4g}" for v in corner) + ")" for corner in (low, high)),
            f"colour space: {decoded.colour_space}",
            f"bytes:        {size:,} ({per_gaussian} per Gaussian)"]


def _file_bytes(path) -> int:
    """The file's size, or for a loose SOG the sum of its folder's files."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent if path.name.lower() == "meta.json" else None
    if folder is None:
        return path.stat().st_size
    return sum(f.stat().st_size for f in folder.iterdir() if f.is_file())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m splatray", description=__doc__)
    subparsers = parser.add_subparsers(required=True, metavar="COMMAND")
    _add_render_parser(subparsers)
    _add_convert_parser(subparsers)
    _add_info_parser(subparsers)
    _add_mesh_parser(subparsers)
    add_train_parser(subparsers)
    add_poses_parser(subparsers)
    add_sweep_parser(subparsers)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError, RuntimeError) as error:
        print(f"splatray: error: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, RenderCancelled):
        print("splatray: cancelled; nothing written", file=sys.stderr)
        return 130
