"""The bench: closed-loop runs, timing, metrics, statistics, reports and the CLI."""
import os as _os

from .metrics import compute_metrics
from .runner import Trajectory, run_closed_loop

__all__ = ["Trajectory", "run_closed_loop", "compute_metrics"]

if _os.environ.get("BENCH_PLUGINS"):   # a child process of a run with plug-ins (bench/plugins.py)
    from .plugins import ENV as _ENV, load as _load
    _load(_os.environ[_ENV].split(","))
