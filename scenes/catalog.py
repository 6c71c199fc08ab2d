"""The registered scenes' names and modules, with nothing imported.

``vitl viz`` checks a scene name against this before its server starts, and prints
the URL before any scene or engine module is imported, so that a browser loads
the page while they are (``scenes.arch`` and ``scenes.reachnn`` check, in
tests/test_structure.py, that these names are exactly theirs, in order).  The names
are a contract that users and checks rely on.
"""

from __future__ import annotations

ARCH_NAMES = (
    "single-pendulum", "tora-relu-tanh", "tora-sigmoid", "tora", "double-pendulum-less", "double-pendulum-more",
    "acc", "unicycle", "nav-point", "nav-set", "attitude", "cartpole", "docking", "quad", "airplane",
)
"""``scenes.arch.NAMES``: the ARCH-COMP AINNCS instances, small ones first."""

VCAS_NAMES = tuple(f"vcas-{kind}-{rate}" for kind in ("middle", "worst") for rate in ("19.5", "22.5", "25.5", "28.5"))
"""``scenes.vcas.NAMES``: ARCH-COMP VCAS, the middle and the any-choice ("worst") pilot at four climb rates."""

ARCH_VARIANTS = ("single-pendulum-wide",)
"""``scenes.arch_variants``: instances with a statement changed here (each says what and why)."""

_ACTIVATIONS = ("relu", "sigmoid", "tanh", "relu_tanh")
REACHNN_CASES = tuple(
    f"b{number}-{act}"
    for number in range(1, 7)
    for act in (("relu", "sigmoid", "tanh", "relu_sigmoid") if number == 3 else _ACTIVATIONS)
)
"""``scenes.reachnn.CASES``: ReachNN benchmark x activation, ``b1-relu`` ... ``b6-relu_tanh``."""

REGISTRY: dict[str, str] = {
    "acc": "scenes.acc",
    "acc-hybrid": "scenes.acc_hybrid",
    "oscillator": "scenes.oscillator",
    "reachnn1": "scenes.reachnn1",
}
REGISTRY.update({f"reachnn-{case}": f"scenes.reachnn:{case}" for case in REACHNN_CASES})
REGISTRY.update({f"arch-{name}": f"scenes.arch:{name}" for name in ARCH_NAMES})
REGISTRY.update({f"arch-{name}": f"scenes.vcas:{name}" for name in VCAS_NAMES})
REGISTRY.update({f"arch-{name}": f"scenes.arch_variants:{name}" for name in ARCH_VARIANTS})
"""Scene name -> module defining ``make_scene()`` (``module:arg``: ``make_scene(arg)``, one per generated case)."""


def is_scene_file(name: str) -> bool:
    """``name`` is a path to a user's scene file rather than a registered name."""
    return name.endswith(".py") or "/" in name


def unknown_scene(name: str) -> str:
    """The sentence for a name that is neither registered nor a path."""
    return f"unknown scene {name!r} (known: {', '.join(sorted(REGISTRY))}; or give a path to a .py file)"
