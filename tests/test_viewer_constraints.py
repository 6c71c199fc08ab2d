"""A nonlinear constraint drawn in the projection (issue 21 item 10): the set where ``g > 0`` on a slice
of the plot window (the other states at X_0's centre), from the part's own level region, in X_u's
colour, with its legend entry.  Assertions on computed values: the boundary lies where ``g = 0``
within the grid's resolution, and the filled cells are where ``g > 0``."""

import time

import numpy as np
import shapely
import viser
from conftest import free_port, limit

from engine.arith.ops import FLOAT_OPS
from engine.geometry import level_polygons, slice_grid
from scenes import get_scene
from vitl_viz.app import ViewerApp
from vitl_viz.figures import view_figure
from vitl_viz.palette import REGION_STYLE, UNSAFE_COLOUR
from vitl_viz.timeplot import phase_view, time_bands

IDLE_S = limit(120.0)


def _change_over_a_cell(g, at, dims, window, n):
    """max of |dg/dx| dx + |dg/dy| dy over the window (finite differences on a grid twice as fine): how
    much g can change across one cell of the ``n x n`` grid."""
    xs, ys, v = slice_grid(g, dims, window, at, 2 * n)
    gy, gx = np.gradient(v, ys, xs)  # (rows are y)
    dx, dy = (np.asarray(window[1], float) - np.asarray(window[0], float)) / (n - 1)
    return float(np.nanmax(np.abs(gx) * dx + np.abs(gy) * dy))


def check_level_set(g, at, dims, window, n=121):
    """Boundary points within one cell of ``g = 0``; polygons hold the samples where ``g`` is clearly
    positive and none where it is clearly negative (random points, seeded)."""
    xs, ys, v = slice_grid(g, dims, window, at, n)
    polys, segs = level_polygons(v, xs, ys)
    tol = _change_over_a_cell(g, at, dims, window, n)
    assert len(segs) > 10 and len(polys) > 10

    def g_at(pts):
        X = np.broadcast_to(at, (len(pts), len(at))).copy()
        X[:, dims[0]], X[:, dims[1]] = pts[:, 0], pts[:, 1]
        return g(X)

    ends = segs.reshape(-1, 2)
    assert np.max(np.abs(g_at(ends))) <= 1.01 * tol, (np.max(np.abs(g_at(ends))), tol)
    # each boundary point is a sign change of g: g differs in sign within one cell of it
    rng = np.random.default_rng(3)
    lo, hi = (np.asarray(w, float) for w in window)
    pts = lo + rng.random((400, 2)) * (hi - lo)
    vals = g_at(pts)
    tree = shapely.STRtree([shapely.Polygon(q) for q in polys])
    inside = np.zeros(len(pts), bool)
    inside[np.unique(tree.query(shapely.points(pts), predicate="intersects")[0])] = True
    clear = np.abs(vals) > 1.5 * tol
    assert clear.sum() > 300, clear.sum()
    assert np.array_equal(inside[clear], vals[clear] > 0) and inside[clear].any() and not inside[clear].all()
    return polys, segs


def test_the_docking_speed_limit_is_drawn_where_it_is_violated_on_the_slice():
    sc = get_scene("arch-docking")
    (part,) = [p for p in sc.problem.parts if p.level_regions()]
    ((label, g),) = part.level_regions()
    assert label == "constraint 0 (sqrt(x3^2 + x4^2) <= 0.2 + 2n sqrt(x1^2 + x2^2)) violated"
    lo, hi = sc.problem.x0.bounds()
    at = 0.5 * (lo + hi)  # (88, 88, 0, 0)
    X = np.array([at, at + [0, 0, 0.5, 0.0]])
    assert np.allclose(g(X), sc.problem.constraints[0].g(X, FLOAT_OPS))
    # speeds (x3, x4): violated outside the circle of radius 0.2 + 2n |(88, 88)| = 0.4557
    polys, segs = check_level_set(g, at, (2, 3), (np.array([-0.6, -0.6]), np.array([0.6, 0.6])))
    r = np.hypot(segs[..., 0], segs[..., 1])
    assert np.allclose(r, 0.2 + 2 * 0.001027 * np.hypot(88.0, 88.0), atol=0.011)
    # position x1 against speed x3 (x2 = 88, x4 = 0): |x3| > 0.2 + 2n sqrt(x1^2 + 88^2), a band each side
    check_level_set(g, at, (0, 2), (np.array([0.0, -0.8]), np.array([150.0, 0.8])))


def test_the_viewer_draws_the_constraint_in_x_u_colour_with_its_legend_entry():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "arch-docking", animate_s=0.0)
    try:
        assert app.wait_idle(IDLE_S)
        label = "constraint 0 (sqrt(x3^2 + x4^2) <= 0.2 + 2n sqrt(x1^2 + x2^2)) violated"
        assert f"{label}, on the *Constraint slice*" in app.gui_legend.content
        assert app.gui_slice.visible and app.gui_slice_note.content == "*Constraint slice*: the other states at X_0's centre."
        label += ", the other states at X_0's centre"
        # the scene's own projection x1 / x2 at zero speed: the limit holds everywhere, nothing drawn
        polys, segs = app.layers.levels["constraint"]
        assert not polys and not len(segs)
        app.worker.post("reset_view", dims=(2, 3))
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S)
        app.nav.zoom_to([-0.6, -0.6], [0.6, 0.6])
        assert app.wait_idle(IDLE_S)
        polys, segs = app.layers.levels["constraint"]
        r = np.hypot(segs[..., 0], segs[..., 1])
        assert len(segs) > 10 and np.allclose(r, 0.4557, atol=0.011)
        names = {h.name: h for h in app.layers.level_nodes}
        fill = names["/sets/constraint"]
        assert "/sets/constraint_outline" in names
        assert tuple(fill.color) == UNSAFE_COLOUR == REGION_STYLE["unsafe"][0]
        assert fill.opacity == REGION_STYLE["unsafe"][1]
        world = app.layers.frame.world(np.concatenate(polys))
        assert np.allclose(fill.vertices[:, :2], world[:, :2])
        # a click reports g at the point, on the same slice: 0.5 - 0.4557 outside the circle, violated
        text = app.nav.pick(np.array([0.5, 0.0]))
        assert f"g = {0.5 - (0.2 + 2 * 0.001027 * np.hypot(88.0, 88.0)):.4g} here, the other states at X_0's centre (violated)" in text, text
        assert "(holds)" in app.nav.pick(np.array([0.1, 0.1]))
        # Export figure: the same region on the phase plane, labelled in the SVG's legend
        st = app.worker.state
        phase = phase_view(st, None, (2, 3), (app.layers.frame.lo, app.layers.frame.hi), {}, None)
        ((text, cells, boundary),) = phase["levels"]
        assert text == label and len(cells) == len(polys) and np.array_equal(boundary, segs)
        svg = view_figure("docking", phase, time_bands(st, None), [2, 3], formats=("svg",))["svg"]
        assert label.replace("<", "&lt;").encode() in svg
    finally:
        app.close()
        server.stop()


def test_the_constraint_slice_follows_the_chosen_instants_set_of_the_theta_shown():
    """*Constraint slice* k: the other states at the centre of the θ shown's time-point set k (its box),
    the circle's radius there 0.2 + 2n |position|; back to X_0's centre at 0."""
    from engine.geometry import set_bounds

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = ViewerApp(server, "arch-docking", animate_s=0.0)
    try:
        st = app.worker.state
        app.worker.post("problem", horizon=4)  # four periods verify in a moment
        app.worker.post("reset_view", dims=(2, 3))
        app.worker.post("reset")
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S) and st.horizon == 4
        app.gui_verify.value = True
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S) and st.current is not None and st.current.flowpipe is not None
        assert app.gui_slice.visible and app.gui_slice.max == 4
        app.nav.zoom_to([-0.6, -0.6], [0.6, 0.6])
        app.gui_slice.value = 3
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S) and app.slice_instant == 3
        lo, hi = set_bounds(st.current.flowpipe.time_point_sets[3])
        centre = 0.5 * (lo + hi)
        at, where = app.layers.slice
        assert np.array_equal(at, centre) and "instant 3's set (t = 3 s) of the θ shown" in where
        assert where in app.gui_slice_note.content
        _, segs = app.layers.levels["constraint"]
        radius = 0.2 + 2 * 0.001027 * np.hypot(centre[0], centre[1])
        assert len(segs) > 10 and np.allclose(np.hypot(segs[..., 0], segs[..., 1]), radius, atol=0.011)
        app.gui_slice.value = 0
        time.sleep(0.05)
        assert app.wait_idle(IDLE_S)
        assert np.array_equal(app.layers.slice[0], 0.5 * np.add(*st.scene.problem.x0.bounds()))
    finally:
        app.close()
        server.stop()
