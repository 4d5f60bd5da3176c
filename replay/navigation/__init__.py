"""Navigation: dead reckoning of DVL velocity and heading into the flown pose graph."""
from .dead_reckoning import FlownTrajectory, dead_reckon

__all__ = ["FlownTrajectory", "dead_reckon"]
