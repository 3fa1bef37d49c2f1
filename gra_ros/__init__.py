"""gra_ros: Geometric Reachability Analysis for grasp planning in cluttered scenes (Azizi et al.)."""

__version__ = "0.1.0"
