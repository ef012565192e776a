"""Settings attached per Blender data type: Scene.splatray, ViewLayer.splatray, Mesh.splatray, PointCloud.splatray
(native splats) and Scene.splatray_optimize (the Optimize panel)."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from .gaussian_object import AXES_ITEMS

METHOD_ITEMS = (
    ("kbuffer", "K-Buffer", "Ordered hits, k at a time (3DGRT-style): fast and equal to Exact up to rounding"),
    ("exact", "Exact", "Every hit on the ray, fully sorted: the reference"),
    ("stochastic", "Stochastic", "Each hit kept with the probability of its alpha, one traversal per sample: "
     "noisy, converges with samples"),
    ("volume", "Volume", "The Gaussians as a density field, ray-marched with empty-space skipping and an adaptive "
     "step (RayGaussX-style)"),
)
SH_VIEW_ITEMS = (
    ("ray", "Ray", "View-dependent colour evaluated along each ray"),
    ("center", "Centre", "Along the direction from the eye to the Gaussian's centre (the 3DGS rasterizer's "
     "convention)"),
)


class SplatrayRenderSettings(bpy.types.PropertyGroup):
    method: EnumProperty(name="Method", items=METHOD_ITEMS, default="kbuffer")
    samples: IntProperty(name="Samples", description="Samples per pixel of final renders", default=1, min=1,
                         soft_max=64, max=4096)
    preview_samples: IntProperty(name="Viewport Samples", description="Samples per pixel in the viewport",
                                 default=1, min=1, soft_max=16, max=4096)
    k: IntProperty(name="Hits per Traversal", description="How many hits a k-buffer traversal collects",
                   default=256, min=1, max=1024)
    alpha_min: FloatProperty(name="Minimum Alpha", description="Hits fainter than this are skipped",
                             default=1 / 255, min=1e-6, max=1.0, precision=5)
    alpha_max: FloatProperty(name="Maximum Alpha", description="A Gaussian's alpha is clamped to this",
                             default=0.99, min=1e-6, max=1.0, precision=3)
    transmittance_min: FloatProperty(name="Minimum Transmittance",
                                     description="A ray stops when less than this much light gets through",
                                     default=1e-4, min=0.0, max=0.999, precision=5)
    bound_scale: FloatProperty(name="Bound Scale", description="Scales the bounding ellipsoid of every "
                               "Gaussian (below 1 trades accuracy for speed)", default=1.0, min=0.01, max=4.0)
    sh_view: EnumProperty(name="SH Direction", items=SH_VIEW_ITEMS, default="ray")
    seed: IntProperty(name="Seed", description="Seed of the sampler", default=0, min=0)
    use_animated_seed: BoolProperty(name="Animated Seed", description="Add the frame number to the seed",
                                    default=False)
    # Adaptive sampling (Cycles' noise threshold): a pixel stops once its noise is below the threshold.
    use_adaptive_sampling: BoolProperty(name="Noise Threshold", default=False,
                                        description="Stop sampling a pixel once the relative standard error of "
                                                    "its mean luminance is below the threshold")
    adaptive_threshold: FloatProperty(name="Threshold", default=0.01, min=1e-4, max=1.0, precision=4,
                                      description="Relative noise at which a pixel stops (lower: less noise, "
                                                  "more samples)")
    adaptive_min_samples: IntProperty(name="Min Samples", default=16, min=1, max=4096,
                                      description="Samples a pixel takes before it may stop")
    # Light paths (Cycles' names and defaults).
    max_bounces: IntProperty(name="Total", description="Most bounces of any kind on a path", default=12, min=0,
                             max=1024)
    diffuse_bounces: IntProperty(name="Diffuse", description="Most diffuse bounces", default=4, min=0, max=1024)
    glossy_bounces: IntProperty(name="Glossy", description="Most glossy (reflection) bounces", default=4, min=0,
                                max=1024)
    transmission_bounces: IntProperty(name="Transmission", description="Most transmission (refraction) bounces",
                                      default=12, min=0, max=1024)
    transparent_bounces: IntProperty(name="Transparent", description="Most surfaces a path passes through where "
                                     "a material's alpha lets it", default=8, min=0, max=1024)
    russian_roulette_after: IntProperty(name="Russian Roulette After", default=3, min=0, max=1024,
                                        description="Bounces after which a path may end at random, weighted by "
                                                    "its throughput")

    # The volume method (docs/rendering_model.md): density scale and the adaptive step, in metres.
    density_scale: FloatProperty(name="Density Scale", description="Scales every Gaussian's density",
                                 default=1.0, min=0.0, soft_max=10.0)
    volume_step_min: FloatProperty(name="Step Min", description="Smallest ray-marching step", default=0.002,
                                   min=1e-6, soft_max=1.0, precision=4, unit="LENGTH")
    volume_step_max: FloatProperty(name="Step Max", description="Largest ray-marching step", default=0.2,
                                   min=1e-6, soft_max=10.0, precision=3, unit="LENGTH")
    volume_beta: FloatProperty(name="Step Distance Ratio", description="The step grows as distance / this",
                               default=500.0, min=1.0, soft_max=5000.0)
    volume_slab_steps: IntProperty(name="Steps per Slab", description="Steps between two gathers of Gaussians",
                                   default=8, min=1, max=1024)
    volume_adaptive_step: BoolProperty(name="Adaptive Step", default=True,
                                       description="Grow the step with distance and transmittance")
    volume_skip_empty: BoolProperty(name="Skip Empty Space", default=True,
                                    description="Jump over slabs where no Gaussian lies")

    BOUNCES = ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "transparent_bounces",
               "russian_roulette_after")
    VOLUME = ("density_scale", "volume_step_min", "volume_step_max", "volume_beta", "volume_slab_steps",
              "volume_adaptive_step", "volume_skip_empty")

    def engine_settings(self, preview: bool = False, film_transparent: bool = True) -> dict:
        """Keyword arguments of splatray.render (method included); film_transparent is Blender's Film >
        Transparent: the camera then sees no world."""
        options = dict(method=self.method, k=self.k, alpha_min=self.alpha_min,
                       alpha_max=max(self.alpha_max, self.alpha_min), transmittance_min=self.transmittance_min,
                       bound_scale=self.bound_scale, sh_view=self.sh_view,
                       spp=self.preview_samples if preview else self.samples,
                       adaptive_threshold=self.adaptive_threshold if self.use_adaptive_sampling else 0.0,
                       adaptive_min_samples=self.adaptive_min_samples,
                       transparent_background=bool(film_transparent))
        options.update({name: getattr(self, name) for name in self.BOUNCES + self.VOLUME})
        return options


class SplatrayViewLayerSettings(bpy.types.PropertyGroup):
    use_pass_alpha: BoolProperty(name="Alpha", description="A pass with the coverage of the Gaussians and the "
                                 "surfaces (the Combined's alpha with Transparent Film)", default=False)
    use_pass_gaussian_mask: BoolProperty(name="Gaussian Mask", default=False,
                                         description="The alpha of the Gaussians in front of the first surface "
                                                     "(what the Gaussians cover of the pixel, seen directly)")
    use_pass_mesh_mask: BoolProperty(name="Mesh Mask", default=False,
                                     description="The surface coverage: how much of the pixel's camera rays reach "
                                                 "a surface, whatever Gaussians are in front of it")


class SplatrayMeshSettings(bpy.types.PropertyGroup):
    is_gaussians: BoolProperty(name="Gaussian Cloud", description="The vertices of this mesh are Gaussians that "
                               "Splatray renders", default=False)
    file_axes: EnumProperty(name="File Axes", items=AXES_ITEMS, default="RDF",
                            description="The axis convention of the file the cloud came from (export writes it)")
    source: StringProperty(name="Source", description="The file the cloud was imported from", subtype="FILE_PATH")


class SplatrayPointCloudSettings(bpy.types.PropertyGroup):
    """Native splats: Blender's own importers keep the file's axes, so nothing is converted unless Splatray's
    importer says so."""
    file_axes: EnumProperty(name="File Axes", items=AXES_ITEMS, default="BLENDER",
                            description="The axis convention of the file the cloud came from (export writes it)")
    source: StringProperty(name="Source", description="The file the cloud was imported from", subtype="FILE_PATH")


class SplatrayOptimizeSettings(bpy.types.PropertyGroup):
    """What the Optimize panel passes to splatray.optimize (the operator's own properties say what each does)."""

    data: StringProperty(name="Dataset", subtype="DIR_PATH",
                         description="NeRF-synthetic, instant-ngp (transforms.json) or COLMAP (sparse/0/) folder")
    out: StringProperty(name="Output", subtype="DIR_PATH",
                        description="Folder for the checkpoint, the PLY and eval.json (empty: beside the .blend)")
    iterations: IntProperty(name="Iterations", default=7000, min=1)
    max_minutes: FloatProperty(name="Time Limit (min)", default=0.0, min=0.0, description="0: no limit")
    budget: IntProperty(name="Gaussian Budget", default=100_000, min=1)
    sh_degree: IntProperty(name="SH Degree", default=3, min=0, max=3)
    resume: BoolProperty(name="Resume", default=False, description="Continue from the output's checkpoint")


CLASSES = (SplatrayRenderSettings, SplatrayViewLayerSettings, SplatrayMeshSettings, SplatrayPointCloudSettings,
           SplatrayOptimizeSettings)


register_classes, unregister_classes = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    register_classes()
    bpy.types.Scene.splatray = PointerProperty(type=SplatrayRenderSettings)
    bpy.types.ViewLayer.splatray = PointerProperty(type=SplatrayViewLayerSettings)
    bpy.types.Mesh.splatray = PointerProperty(type=SplatrayMeshSettings)
    bpy.types.PointCloud.splatray = PointerProperty(type=SplatrayPointCloudSettings)
    bpy.types.Scene.splatray_optimize = PointerProperty(type=SplatrayOptimizeSettings)


def unregister() -> None:
    del bpy.types.Scene.splatray_optimize
    del bpy.types.PointCloud.splatray
    del bpy.types.Mesh.splatray
    del bpy.types.ViewLayer.splatray
    del bpy.types.Scene.splatray
    unregister_classes()
