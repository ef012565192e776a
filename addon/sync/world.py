"""The world: its Background node (a colour times strength, or an environment image) as splatray.World."""

from __future__ import annotations

import numpy as np

from .materials import image_file, uses_nodes


def world_settings(world) -> tuple[tuple[float, float, float], str | None, float]:
    """(colour, environment image path or None, strength) of a world.

    Read from the Background node linked to the active World Output: its colour times strength, or an
    Environment Texture file on its colour (then the colour is the image's mean, as a flat stand-in). Without
    nodes (or with other nodes), world.color.
    """
    if world is None:
        return (0.0, 0.0, 0.0), None, 1.0
    tree = world.node_tree if uses_nodes(world) else None
    if tree is not None:
        for node in tree.nodes:
            if node.type == "OUTPUT_WORLD" and node.is_active_output and node.inputs["Surface"].is_linked:
                source = node.inputs["Surface"].links[0].from_node
                if source.type != "BACKGROUND" or source.inputs["Strength"].is_linked:
                    break
                strength = float(source.inputs["Strength"].default_value)
                color = source.inputs["Color"]
                if not color.is_linked:
                    return tuple(float(c) * strength for c in color.default_value[:3]), None, 1.0
                texture = color.links[0].from_node
                if texture.type == "TEX_ENVIRONMENT" and texture.image is not None:
                    path = image_file(texture.image)
                    if path is not None:
                        mean = _image_mean(texture.image)
                        return tuple(c * strength for c in mean), path, strength
                break
    return tuple(float(c) for c in world.color[:3]), None, 1.0


def _image_mean(image) -> tuple[float, float, float]:
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    channels = max(image.channels, 1)
    mean = pixels.reshape(-1, channels).mean(0)
    return tuple(float(mean[min(i, channels - 1)]) for i in range(3))
