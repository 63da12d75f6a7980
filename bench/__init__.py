"""The bench: closed-loop runs, timing, metrics, statistics, reports and the CLI."""
from .metrics import compute_metrics
from .runner import Trajectory, run_closed_loop

__all__ = ["Trajectory", "run_closed_loop", "compute_metrics"]
