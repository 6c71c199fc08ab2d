"""Baseline controllers the paper compares against (LQR; DDPG is planned)."""
