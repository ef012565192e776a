"""Headless Blender rendering through Splatray: `python -m splatray.blender render scene.blend --frames 1-10
--out DIR`.

This module does not import bpy itself: it checks that Blender's bpy module is installed in this Python, finds the
Splatray add-on (SPLATRAY_ADDON=path, else a repository checkout that holds this file or the current directory,
else the extension installed in Blender's user extensions) and hands the command line to the add-on's batch module.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

ADDON_PACKAGE = "splatray_addon"
INSTALL_HINT = ("pip install bpy==5.0.1 (Blender as a Python module; it needs Python 3.11 and numpy<2), or use the "
                "Blender executable: blender -b scene.blend -E SPLATRAY -f 1")


def is_addon_root(path: Path) -> bool:
    return (path / "blender_manifest.toml").is_file() and (path / "addon" / "batch.py").is_file()


def checkout_candidates() -> list[Path]:
    here = Path(__file__).resolve()
    cwd = Path.cwd().resolve()
    return [here.parents[2], cwd, *cwd.parents]


def extension_candidates() -> list[Path]:
    """Where Blender installs extensions for this user (found without bpy): BLENDER_USER_EXTENSIONS, else under
    its configuration folder (BLENDER_USER_CONFIG's, or ~/.config/blender), every version, newest first."""
    extensions = os.environ.get("BLENDER_USER_EXTENSIONS")
    if extensions:
        return [repo / "splatray" for repo in sorted(Path(extensions).glob("*"))]
    config = os.environ.get("BLENDER_USER_CONFIG")
    root = Path(config).parent.parent if config else Path.home() / ".config" / "blender"

    def version(path: Path) -> tuple:
        return tuple(int(part) for part in path.name.split(".") if part.isdigit())

    versions = sorted((p for p in root.glob("*") if p.is_dir() and version(p)), key=version, reverse=True)
    return [repo / "splatray" for v in versions for repo in sorted((v / "extensions").glob("*"))]


def find_addon() -> Path | None:
    explicit = os.environ.get("SPLATRAY_ADDON")
    if explicit:
        path = Path(explicit).expanduser().resolve()
        if not is_addon_root(path):
            raise SystemExit(f"splatray.blender: error: SPLATRAY_ADDON={explicit} is not the Splatray add-on "
                             "(no blender_manifest.toml and addon/batch.py there)")
        return path
    for path in checkout_candidates():
        if is_addon_root(path):
            return path
    for path in extension_candidates():
        if is_addon_root(path):
            return path
    return None


def load_addon(root: Path):
    """Imports the add-on at `root` as a package (its own name when Blender already loaded it as an extension)."""
    for name, module in list(sys.modules.items()):
        if name.endswith(".splatray") and getattr(module, "__file__", None) and \
                Path(module.__file__).resolve() == (root / "__init__.py").resolve():
            return module
    if ADDON_PACKAGE in sys.modules:
        return sys.modules[ADDON_PACKAGE]
    spec = importlib.util.spec_from_file_location(ADDON_PACKAGE, root / "__init__.py",
                                                  submodule_search_locations=[str(root)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[ADDON_PACKAGE] = module
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> int:
    try:
        has_bpy = importlib.util.find_spec("bpy") is not None
    except ValueError:  # a placeholder module without a spec
        has_bpy = "bpy" in sys.modules and sys.modules["bpy"] is not None
    if not has_bpy:
        print(f"splatray.blender: error: Blender's bpy module is not installed in {sys.executable}: {INSTALL_HINT}",
              file=sys.stderr)
        return 2
    root = find_addon()
    if root is None:
        print("splatray.blender: error: the Splatray add-on was not found: install the extension zip in Blender, "
              "run from a Splatray checkout, or set SPLATRAY_ADDON to its directory", file=sys.stderr)
        return 2
    package = load_addon(root)
    batch = importlib.import_module(f"{package.__name__}.addon.batch")
    return batch.main(argv)


if __name__ == "__main__":
    sys.exit(main())
