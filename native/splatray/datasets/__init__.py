"""Posed-image datasets for training: NeRF-synthetic, COLMAP sparse models, instant-ngp transforms.json."""

from .views import TEST_EVERY, View, split_views
from .nerf_synthetic import load_nerf_synthetic
from .dataset import Dataset, dataset_axes, detect_format, load_dataset
from .colmap import ColmapScene, load_colmap
from .instant_ngp import load_instant_ngp

__all__ = ["View", "Dataset", "ColmapScene", "TEST_EVERY", "dataset_axes", "detect_format", "load_colmap",
           "load_dataset", "load_instant_ngp", "load_nerf_synthetic", "split_views"]
