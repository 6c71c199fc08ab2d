"""Number types for verification: intervals and Taylor models."""

from .interval import Interval

__all__ = ["Interval"]
