"""Baseline controllers the paper compares against: LQR (lqr.py) and DDPG (ddpg.py)."""
