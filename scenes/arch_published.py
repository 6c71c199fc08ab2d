"""The field's best published times for the ARCH-COMP AINNCS instances (what `vitl suite arch-comp`
prints beside its own).

Source: the ARCH-COMP 2026 AINNCS friendly-competition report, as quoted in the project's
benchmark notes (``benchmarks/README.md`` of the shared problem statements, "The field's best
published times"); the tools ran on their own hardware, so a ratio to ours says how far apart
the two are, not which tool is faster on one machine.  Per instance: the fastest tool's name,
its time in seconds and the outcome it reported (``V`` verified, ``F`` falsified, ``U``
unknown); a note where the instance it solved differs from ours.
"""

from __future__ import annotations

SOURCE = "ARCH-COMP 2026 AINNCS report (as quoted in the shared benchmark notes; their hardware)"

PUBLISHED: dict[str, tuple[str, float, str, str]] = {
    "arch-acc": ("JuliaReach", 0.49, "V", ""),
    "arch-airplane": ("JuliaReach", 1.92, "F", ""),
    "arch-attitude": ("CORA", 5.23, "V", ""),
    "arch-cartpole": ("CORA", 227.0, "V", "on 0.4x the initial set's radius"),
    "arch-docking": ("CORA", 95.0, "U", "unknown for every tool"),
    "arch-double-pendulum-less": ("CORA", 5.60, "V", ""),
    "arch-double-pendulum-more": ("JuliaReach", 0.39, "F", ""),
    "arch-nav-point": ("CROWN-Reach", 135.0, "V", ""),
    "arch-nav-set": ("CORA", 2.27, "V", ""),
    "arch-quad": ("CORA", 33.4, "V", ""),
    "arch-single-pendulum": ("CORA", 4.08, "V", ""),
    "arch-tora": ("CROWN-Reach", 2.85, "V", ""),
    "arch-tora-relu-tanh": ("JuliaReach", 0.115, "V", ""),
    "arch-tora-sigmoid": ("JuliaReach", 0.146, "V", ""),
    "arch-unicycle": ("JuliaReach", 7.09, "V", ""),
    **{f"arch-vcas-{kind}-{rate}": ("CROWN-Reach", 0.030, "", "the fastest of 0.03-0.22 s an instance")
       for kind in ("middle", "worst") for rate in ("19.5", "22.5", "25.5", "28.5")},
}
"""Scene name -> (tool, seconds, outcome, note)."""
