"""Settings attached per Blender data type: Scene.splatray, ViewLayer.splatray, Mesh.splatray, PointCloud.splatray
(native splats) and Scene.splatray_optimize (the Optimize panel). The render settings, the training options and
the pass toggles are made from their tables (splatray.settings.SETTINGS, splatray.train.trainer.TRAIN_OPTIONS,
engine.PASSES)."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from splatray.settings import SETTINGS, Setting
from splatray.train.trainer import TRAIN_OPTIONS

from .engine import PASSES
from .gaussian_object import AXES_ITEMS

# The render settings follow from the engine's table (splatray.settings.SETTINGS: names, defaults, ranges,
# labels, descriptions) through these explicit maps; tests/native/test_settings.py proves they agree.
RENAMED = {"spp": "samples"}  # engine setting -> Blender property (Cycles' name)
# Not shown: Film > Transparent decides the background, Performance > Threads the threads.
NOT_SHOWN = ("transparent_background", "threads")
# Blender's display of some settings; adaptive_threshold's default is what the Noise Threshold toggle starts from
# (the engine's 0 means off, which the toggle says here).
DISPLAY = {
    "spp": dict(soft_max=64), "alpha_min": dict(precision=5), "alpha_max": dict(precision=3),
    "transmittance_min": dict(precision=5), "adaptive_threshold": dict(default=0.01, precision=4),
    "density_scale": dict(soft_max=10.0), "volume_step_min": dict(precision=4, soft_max=1.0, unit="LENGTH"),
    "volume_step_max": dict(precision=3, soft_max=10.0, unit="LENGTH"), "volume_beta": dict(soft_max=5000.0),
    "sample_clamp_direct": dict(soft_max=100.0), "sample_clamp_indirect": dict(soft_max=100.0),
    "blur_glossy": dict(soft_max=5.0),
}
ENUM_ITEMS = {  # label and description of each member of the engine's enums
    "method": {
        "kbuffer": ("K-Buffer", "Ordered hits, k at a time (3DGRT-style): fast and equal to Exact up to rounding"),
        "exact": ("Exact", "Every hit on the ray, fully sorted: the reference"),
        "stochastic": ("Stochastic", "Each hit kept with the probability of its alpha, one traversal per sample: "
                       "noisy, converges with samples"),
        "volume": ("Volume", "The Gaussians as a density field, ray-marched with empty-space skipping and an "
                   "adaptive step (RayGaussX-style)"),
    },
    "sh_view": {
        "ray": ("Ray", "View-dependent colour evaluated along each ray"),
        "center": ("Centre", "Along the direction from the eye to the Gaussian's centre (the 3DGS rasterizer's "
                   "convention)"),
    },
}
BLENDER_INT_MAX = 2**31 - 1  # Blender's IntProperty is a signed 32-bit int


def blender_property(setting: Setting, **display):
    """The bpy property of one setting (a render setting, a training option): its label, description, default
    and range; `display` adds to them or overrides them."""
    options = dict(name=setting.label, description=setting.description, default=setting.default)
    options.update(display)
    if setting.choices:
        items = ENUM_ITEMS[setting.name]
        return EnumProperty(items=[(choice, *items[choice]) for choice in setting.choices], **options)
    if setting.type is bool:
        return BoolProperty(**options)
    bounds = {"min": setting.minimum, "max": setting.maximum}
    if setting.type is int:
        bounds["max"] = min(BLENDER_INT_MAX, setting.maximum if setting.maximum is not None else BLENDER_INT_MAX)
    options.update({key: value for key, value in bounds.items() if value is not None})
    return (IntProperty if setting.type is int else FloatProperty)(**options)
COLOR_SPACE_ITEMS = (
    ("srgb", "sRGB", "Display-referred colours, as 3DGS trains on photos: the render shows the trained picture"),
    ("linear", "Linear", "Scene-linear colours, for captures trained on linear images"),
)
# Denoising is a step after the render (splatray.denoise), with Cycles' property names and defaults.
INPUT_PASSES_ITEMS = (
    ("RGB", "None", "Denoise from the colour alone"),
    ("RGB_ALBEDO", "Albedo", "Use the albedo pass as a guide"),
    ("RGB_ALBEDO_NORMAL", "Albedo and Normal", "Use the albedo and normal passes as guides"),
)
PREFILTER_ITEMS = (
    ("NONE", "None", "The guides are taken as clean (no noise)"),
    ("FAST", "Fast", "The denoiser allows for noise in the guides"),
    ("ACCURATE", "Accurate", "The guides are denoised first"),
)
QUALITY_ITEMS = (("HIGH", "High", ""), ("BALANCED", "Balanced", ""), ("FAST", "Fast", ""))
DENOISER_ITEMS = (("OPENIMAGEDENOISE", "OpenImageDenoise", "Intel's denoiser, on the CPU"),)


class SplatrayRenderSettings(bpy.types.PropertyGroup):
    use_animated_seed: BoolProperty(name="Animated Seed", description="Add the frame number to the seed",
                                    default=False)
    # Adaptive sampling (Cycles' noise threshold): a pixel stops once its noise is below the threshold.
    use_adaptive_sampling: BoolProperty(name="Noise Threshold", default=False,
                                        description="Stop sampling a pixel once the relative standard error of "
                                                    "its mean luminance is below the threshold")

    VOLUME = tuple(name for name in SETTINGS if name == "density_scale" or name.startswith("volume_"))

    # Denoising (Cycles' names and defaults): final renders, and the viewport.
    use_denoising: BoolProperty(name="Denoise", default=True, description="Denoise the rendered image")
    denoiser: EnumProperty(name="Denoiser", items=DENOISER_ITEMS, default="OPENIMAGEDENOISE")
    denoising_input_passes: EnumProperty(name="Passes", items=INPUT_PASSES_ITEMS, default="RGB_ALBEDO_NORMAL")
    denoising_prefilter: EnumProperty(name="Prefilter", items=PREFILTER_ITEMS, default="ACCURATE")
    denoising_quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="HIGH")
    use_preview_denoising: BoolProperty(name="Viewport Denoise", default=False,
                                        description="Denoise the image in the 3D viewport")
    preview_denoiser: EnumProperty(name="Viewport Denoiser", items=DENOISER_ITEMS, default="OPENIMAGEDENOISE")
    preview_denoising_input_passes: EnumProperty(name="Passes", items=INPUT_PASSES_ITEMS, default="RGB_ALBEDO")
    preview_denoising_prefilter: EnumProperty(name="Prefilter", items=PREFILTER_ITEMS, default="FAST")
    preview_denoising_quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="BALANCED")

    def engine_settings(self, preview: bool = False, film_transparent: bool = True) -> dict:
        """Keyword arguments of splatray.render (method included); film_transparent is Blender's Film >
        Transparent: the camera then sees no world."""
        options = {name: getattr(self, RENAMED.get(name, name)) for name in SETTINGS if name not in NOT_SHOWN}
        options.update(spp=self.preview_samples if preview else self.samples,
                       alpha_max=max(self.alpha_max, self.alpha_min),
                       adaptive_threshold=self.adaptive_threshold if self.use_adaptive_sampling else 0.0,
                       transparent_background=bool(film_transparent))
        return options

    def denoise_settings(self, preview: bool = False):
        """splatray.denoise.DenoiseSettings of the final render (or the viewport), None when denoising is off."""
        from splatray.denoise import DenoiseSettings
        prefix = "preview_" if preview else ""
        if not (self.use_preview_denoising if preview else self.use_denoising):
            return None
        return DenoiseSettings(*(getattr(self, f"{prefix}denoising_{name}")
                                 for name in ("input_passes", "prefilter", "quality")))


SplatrayRenderSettings.__annotations__.update(
    {RENAMED.get(name, name): blender_property(setting, **DISPLAY.get(name, {})) for name, setting in SETTINGS.items()
     if name not in NOT_SHOWN},
    preview_samples=blender_property(SETTINGS["spp"], name="Viewport Samples", soft_max=16,
                                     description="Samples per pixel in the viewport"))


class SplatrayViewLayerSettings(bpy.types.PropertyGroup):
    """Our pass toggles (engine.PASSES; the others are Blender's own ViewLayer properties)."""


SplatrayViewLayerSettings.__annotations__.update(
    {p.toggle: BoolProperty(name=p.name, description=p.description, default=False) for p in PASSES if p.ours})


class SplatrayMeshSettings(bpy.types.PropertyGroup):
    is_gaussians: BoolProperty(name="Gaussian Cloud", description="The vertices of this mesh are Gaussians that "
                               "Splatray renders", default=False)
    file_axes: EnumProperty(name="File Axes", items=AXES_ITEMS, default="RDF",
                            description="The axis convention of the file the cloud came from (export writes it)")
    source: StringProperty(name="Source", description="The file the cloud was imported from", subtype="FILE_PATH")
    color_space: EnumProperty(name="Colour Space", items=COLOR_SPACE_ITEMS, default="srgb",
                              description="What the Gaussians' colours are (the trainer records it)")


class SplatrayPointCloudSettings(bpy.types.PropertyGroup):
    """Native splats: Blender's own importers keep the file's axes, so nothing is converted unless Splatray's
    importer says so."""
    file_axes: EnumProperty(name="File Axes", items=AXES_ITEMS, default="BLENDER",
                            description="The axis convention of the file the cloud came from (export writes it)")
    source: StringProperty(name="Source", description="The file the cloud was imported from", subtype="FILE_PATH")
    color_space: EnumProperty(name="Colour Space", items=COLOR_SPACE_ITEMS, default="srgb",
                              description="What the Gaussians' colours are (the trainer records it)")


# The training options the add-on offers: TRAIN_OPTIONS' shown rows, named, ranged and described as the train
# command's flags, so that the trainer's command line follows from them (optimize.splatray_command).
TRAINING_SHOWN = tuple(name for name, entry in TRAIN_OPTIONS.items() if entry.shown)


def training_property(name: str, **display):
    """The bpy property of a training option; one without a default (None: none) is 0, which TrainConfig reads
    as none."""
    setting = TRAIN_OPTIONS[name].setting
    return blender_property(setting, **{**({"default": 0} if setting.default is None else {}), **display})


class SplatrayTrainingOptions:
    """Where a training run goes and the training options: the one set of properties of the Optimize panel's
    settings (Scene.splatray_optimize) and of the operators that start a run (optimize, import photos)."""

    def training_options(self) -> dict:
        """{option: value} of the shown training options (the train command's flags: training_arguments)."""
        return {name: getattr(self, name) for name in TRAINING_SHOWN}


SplatrayTrainingOptions.__annotations__ = {
    "out": StringProperty(name="Output", subtype="DIR_PATH",
                          description="Folder for checkpoint.npz, point_cloud.ply and eval.json (empty: beside the "
                                      ".blend, or a temporary folder)"),
    **{name: training_property(name) for name in TRAINING_SHOWN},
    "resume": BoolProperty(name="Resume", default=False, description="Continue from the output folder's checkpoint"),
}
DATASET_PROPERTY = StringProperty(name="Dataset", subtype="FILE_PATH",
                                  description="NeRF-synthetic (transforms_train.json), instant-ngp (transforms.json) "
                                              "or COLMAP (sparse/0/, images/) folder; or a folder of photos, or a "
                                              "video (COLMAP solves their poses first)")


class SplatrayOptimizeSettings(SplatrayTrainingOptions, bpy.types.PropertyGroup):
    """What the Optimize panel shows and passes to splatray.optimize: the dataset, then the training options."""

    data: DATASET_PROPERTY

    SHOWN = ("data", *SplatrayTrainingOptions.__annotations__)  # the panel's order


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
