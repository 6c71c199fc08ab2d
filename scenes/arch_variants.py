"""Stricter variants of ARCH-COMP instances, for showing a repair (``vitl learn``).

``arch-single-pendulum-wide``: Single Pendulum with ``x1(0) in [1, 1.2]`` (the shared
specification file says ``[1, 1.175]``, under which the shipped network is proved).
On the wider set the shipped network is violated: the run from ``(1.2, 0.2)`` is
still outside ``x1 in [0, 1]`` at ``t = 0.5``.  Everything else (plant, network,
verifier settings, repair defaults) is ``arch-single-pendulum``'s.
"""

from __future__ import annotations

import dataclasses

from engine.scene import Scene
from engine.sets import Box
from scenes.arch import make_scene as make_arch_scene

VARIANTS = ("single-pendulum-wide",)


def make_scene(name: str = "single-pendulum-wide") -> Scene:
    """The scene ``arch-<name>``."""
    if name != "single-pendulum-wide":
        raise ValueError(f"unknown variant {name!r} (known: {', '.join(VARIANTS)})")
    base = make_arch_scene("single-pendulum")
    return dataclasses.replace(
        base,
        name="arch-single-pendulum-wide",
        title="ARCH-COMP Single Pendulum, wider X_0 (x1 in [1, 1.2])",
        problem=base.problem.with_x0(Box([1.0, 0.0], [1.2, 0.2])),
        description="Single Pendulum with x1(0) in [1, 1.2] instead of the shared specification's [1, 1.175]: "
                    "the shipped network is violated there (a stricter variant for showing a repair).",
    )
