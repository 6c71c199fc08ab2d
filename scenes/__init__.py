"""Benchmark scenes and their registry.

``get_scene("acc")`` builds a registered scene; ``get_scene("path/to/file.py")``
loads a user's scene file (a module with ``make_scene() -> engine.scene.Scene``).
"""

from __future__ import annotations

import importlib

from engine.scene import Scene, SceneError, load_scene_file
from scenes.arch import NAMES as ARCH_NAMES
from scenes.reachnn import CASES as REACHNN_CASES

REGISTRY: dict[str, str] = {
    "acc": "scenes.acc",
    "acc-hybrid": "scenes.acc_hybrid",
    "oscillator": "scenes.oscillator",
    "reachnn1": "scenes.reachnn1",
}
REGISTRY.update({f"reachnn-{case}": f"scenes.reachnn:{case}" for case in REACHNN_CASES})
REGISTRY.update({f"arch-{name}": f"scenes.arch:{name}" for name in ARCH_NAMES})
REGISTRY.update({f"arch-{name}": f"scenes.arch_variants:{name}" for name in ("single-pendulum-wide",)})
"""Scene name -> module defining ``make_scene()`` (``module:arg``: ``make_scene(arg)``, one per generated case)."""

__all__ = ["REGISTRY", "get_scene", "list_scenes"]


def get_scene(name: str) -> Scene:
    """A registered scene by name, or a scene file by path (``*.py``)."""
    if name.endswith(".py") or "/" in name:
        return load_scene_file(name)
    if name not in REGISTRY:
        raise SceneError(f"unknown scene {name!r} (known: {', '.join(sorted(REGISTRY))}; or give a path to a .py file)")
    module, _, arg = REGISTRY[name].partition(":")
    make = importlib.import_module(module).make_scene
    return make(arg) if arg else make()


def list_scenes() -> list[Scene]:
    """Every registered scene, in name order."""
    return [get_scene(n) for n in sorted(REGISTRY)]
