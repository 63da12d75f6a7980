"""Stable-Baselines3 agents as benchmark controllers: ``td3``, ``sac``, ``sb3_ddpg`` and ``sb3:ALGO``.

config.py (SB3's defaults, the documented changes and the per-case step budgets), train.py
(training on the case's training episodes and the run's model cache), policy.py (the
deterministic policy as a numpy forward pass), controller.py (the benchmark interface)."""
from .config import BUDGETS, SB3Config, changes_from_sb3_defaults
from .controller import SB3Controller

__all__ = ["SB3Controller", "SB3Config", "BUDGETS", "changes_from_sb3_defaults"]
