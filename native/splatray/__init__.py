"""Splatray: ray tracing of 3D Gaussian particles and meshes, usable without Blender."""

from . import metrics, transform
from .camera import Camera
from .cloud import DegenerateGaussiansWarning, GaussianCloud
from .io import load, save
from .render import METHODS, Image, RenderCancelled, RenderSettings, render
from .scene import Light, Material, Scene, World, gaussian_set

__all__ = ["Camera", "DegenerateGaussiansWarning", "GaussianCloud", "Image", "Light", "METHODS", "Material",
           "RenderCancelled", "RenderSettings", "Scene", "World", "gaussian_set", "load", "render", "save"]
