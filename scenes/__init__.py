"""Benchmark scenes and their registry.

``get_scene("acc")`` builds a registered scene; ``get_scene("path/to/file.py")``
loads a user's scene file (a module with ``make_scene() -> engine.scene.Scene``).
"""

from __future__ import annotations

import importlib

from scenes.catalog import ARCH_NAMES, REACHNN_CASES, REGISTRY, is_scene_file, unknown_scene

__all__ = ["ARCH_NAMES", "REACHNN_CASES", "REGISTRY", "get_scene", "list_scenes"]


def get_scene(name: str):
    """A registered scene by name, or a scene file by path (``*.py``): an :class:`engine.scene.Scene`.

    The engine is imported here, not with the package: ``vitl viz`` reads
    :data:`REGISTRY` before it starts its server.
    """
    from engine.scene import SceneError, load_scene_file

    if is_scene_file(name):
        return load_scene_file(name)
    if name not in REGISTRY:
        raise SceneError(unknown_scene(name))
    module, _, arg = REGISTRY[name].partition(":")
    make = importlib.import_module(module).make_scene
    return make(arg) if arg else make()


def list_scenes() -> list:
    """Every registered scene, in name order."""
    return [get_scene(n) for n in sorted(REGISTRY)]
