"""The colours of every figure vitl draws, one per meaning: the viewer's plot and time plot
(:mod:`vitl_viz.layers`, :mod:`vitl_viz.timeplot`) and the matplotlib figures
(:mod:`vitl_viz.figures`) take them from here.

Okabe-Ito's colour-blind-safe palette (issue 21 item 13): the sets of the property, the X_I
verdicts, the violations and the metric curves never share a colour; the flowpipe is coloured by time
(:func:`vitl_viz.plot.time_colours`, viridis-like), greys are for what has no verdict.
"""

from __future__ import annotations

X0_COLOUR = (0, 114, 178)  # blue
GOAL_COLOUR = (0, 158, 115)  # bluish green
UNSAFE_COLOUR = (213, 94, 0)  # vermillion
SAFE_COLOUR = (0, 0, 0)  # black, an outline only: the safe set is everything inside it
CONDITION_COLOUR = (230, 159, 0)  # orange: a region over a time window
PROVED_COLOUR = (86, 180, 233)  # sky blue
VIOLATION = (204, 121, 167)  # reddish purple: a violated X_I cell, a period meeting X_u, a run that fails
GREY, LIGHT = (150, 150, 150), (205, 205, 215)
TRAJ_SAFE = (70, 70, 90)
CELL_COLOUR = {"proved": PROVED_COLOUR, "violated": VIOLATION, "unknown": GREY, "pending": LIGHT}
REGION_STYLE = {  # a region's first word -> colour, fill opacity (None: outline only), z
    "unsafe": (UNSAFE_COLOUR, 0.25, 0.001), "safe": (SAFE_COLOUR, None, 0.0011), "condition": (CONDITION_COLOUR, 0.15, 0.0011),
    "goal": (GOAL_COLOUR, 0.25, 0.0012), "x0": (X0_COLOUR, 0.25, 0.0014),
}
GROUP_COLOUR = {"proved": PROVED_COLOUR, "violated": VIOLATION, "unknown": GREY}  # a verdict's group (a title, a cell)
FLOWPIPE_BAND = (33, 145, 140)  # the time plot's band of the flowpipe: the middle of its time colours (plot.VIRIDIS)
CURVE_COLOUR = (90, 90, 90)  # a learning curve: a neutral dark grey (no set is drawn beside it)
# the viewer's metric curves (Status folder), a metric's terms in order (d_u then d_g, W_u then W_g):
# Paul Tol's indigo and wine, dark on white and apart from every colour above; the second also dashed
METRIC_COLOURS = ((51, 34, 136), (136, 34, 85))
METRIC_DASHES = (None, (6, 3))


def hex_colour(c) -> str:
    """``#rrggbb`` of an (r, g, b) colour (matplotlib's form)."""
    return "#{:02x}{:02x}{:02x}".format(*(int(x) for x in c[:3]))


def rgba_css(c, alpha: float = 1.0) -> str:
    """``rgba(r, g, b, alpha)`` of an (r, g, b) colour (the browser's form)."""
    return f"rgba({int(c[0])}, {int(c[1])}, {int(c[2])}, {alpha:g})"
