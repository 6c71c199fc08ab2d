"""Cooperative cancellation (engine.cancel): a check stops a verification at its next control period."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from engine.cancel import checkpoint, checks
from engine.reach import SplitReachOptions, TaylorReachOptions, verify
from scenes.oscillator import PAPER_NETWORK, make_problem


class Stop(Exception):
    pass


def _stop_at(n: int, calls: list):
    def check():
        calls.append(threading.current_thread().name)
        if len(calls) >= n:
            raise Stop

    return check


def test_a_check_stops_the_taylor_verifier_at_a_control_period_and_leaves_no_result():
    problem = make_problem()
    calls: list = []
    with pytest.raises(Stop), checks(_stop_at(4, calls)):
        verify(problem, PAPER_NETWORK, TaylorReachOptions())
    assert len(calls) == 4  # periods 0..3 started; the fourth check stopped it
    # the check is gone afterwards: the same verification runs to its end
    res = verify(problem, PAPER_NETWORK, TaylorReachOptions())
    assert len(res.flowpipe.time_interval_sets) == problem.horizon


def test_every_period_is_a_checkpoint_and_checks_nest():
    problem = make_problem()
    outer, inner = [], []
    with checks(lambda: outer.append(1)):
        with checks(lambda: inner.append(1)):
            res = verify(problem, PAPER_NETWORK, TaylorReachOptions())
        checkpoint()
    layers = len(PAPER_NETWORK.layers)  # each period is a checkpoint, and each layer of its network
    assert len(inner) == len(res.flowpipe.time_interval_sets) * (1 + layers) and len(res.flowpipe.time_interval_sets) == problem.horizon
    assert outer == [1]  # the outer check is back after the inner body


def test_a_split_checks_between_cells_and_inside_them():
    problem = make_problem()
    calls: list = []
    options = SplitReachOptions(TaylorReachOptions(), (2, 1))
    per_period = 1 + len(PAPER_NETWORK.layers)  # the period's check and its network's layers'
    stop = 1 + problem.horizon * per_period + 1 + 2 * per_period
    with pytest.raises(Stop), checks(_stop_at(stop, calls)):
        verify(problem, PAPER_NETWORK, options)
    # cell 1: its check and its periods; cell 2: its check and two periods
    assert len(calls) == stop


def test_a_check_is_per_thread():
    problem = make_problem()
    calls: list = []
    out = {}

    def other():
        out["res"] = verify(problem, PAPER_NETWORK, TaylorReachOptions())

    with checks(_stop_at(1, calls)):
        t = threading.Thread(target=other, name="other")
        t.start()
        t.join(120)
    assert calls == [] and np.isfinite(out["res"].flowpipe.time_interval_sets[-1].points).all()
