"""Replay memory RM (§4, Table 1: 1e5 transitions, oldest discarded) and the §8.5 filter."""
from __future__ import annotations

import numpy as np
import torch

from .networks import Batch

__all__ = ["ReplayMemory"]


class ReplayMemory:
    """Circular store of transitions ``⟨s, a, r, s'⟩`` in network units (normalised states and
    actions, rewards as given), one row ``[s | a | r | s']`` per transition in a preallocated
    float tensor; minibatches are drawn uniformly with replacement from a ``torch.Generator``.

    §8.5 filter: "once … the system attains steady state the action and observation remains same
    hence these repetitive data are not sent to replay memory".  With ``filter_tol`` set, a
    transition is *not* stored when the plant is at steady state (``max|s' − s| ≤ tol``) and the
    tuple repeats the last stored one (every entry of ``s, a, s'`` within ``tol`` and the same
    reward).  ``n_filtered`` counts the transitions dropped.
    """

    def __init__(self, capacity: int, ns: int, nu: int, generator: torch.Generator,
                 filter_tol: float | None = None, dtype: torch.dtype = torch.float32) -> None:
        self.capacity, self.ns, self.nu = int(capacity), int(ns), int(nu)
        self.width = 2 * ns + nu + 1
        self.data = torch.zeros(self.capacity, self.width, dtype=dtype)
        self._np = self.data.numpy()
        self.generator = generator
        self.filter_tol = filter_tol
        self.size = 0
        self.pos = 0
        self.n_added = 0
        self.n_filtered = 0
        self._last: np.ndarray | None = None

    def clear(self) -> None:
        """Forget every stored transition (counters too)."""
        self.size = self.pos = self.n_added = self.n_filtered = 0
        self._last = None

    def __len__(self) -> int:
        return self.size

    def is_repeat(self, row: np.ndarray) -> bool:
        """§8.5: steady state and the same tuple as the last stored one (see class doc)."""
        if self.filter_tol is None or self._last is None:
            return False
        ns, nu, tol = self.ns, self.nu, self.filter_tol
        s, s2 = row[:ns], row[ns + nu + 1:]
        if np.max(np.abs(s2 - s)) > tol:
            return False
        if row[ns + nu] != self._last[ns + nu]:
            return False
        return bool(np.max(np.abs(row - self._last)) <= tol)

    def add(self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray) -> bool:
        """Store one transition (unless §8.5 drops it); returns whether it was stored."""
        row = np.concatenate([s, a, [r], s2]).astype(self._np.dtype)
        if self.is_repeat(row):
            self.n_filtered += 1
            return False
        self._np[self.pos] = row
        self._last = row
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.n_added += 1
        return True

    def sample(self, batch_size: int) -> Batch:
        """A uniform minibatch (with replacement) as views of one gathered tensor."""
        idx = torch.randint(0, self.size, (batch_size,), generator=self.generator)
        x = self.data.index_select(0, idx)
        ns, nu = self.ns, self.nu
        return Batch(s=x[:, :ns], a=x[:, ns:ns + nu], r=x[:, ns + nu:ns + nu + 1], s2=x[:, ns + nu + 1:])

    def state_dict(self) -> dict:
        return {"data": self.data[: self.size].clone(), "pos": self.pos, "size": self.size,
                "n_added": self.n_added, "n_filtered": self.n_filtered}

    def load_state_dict(self, sd: dict) -> None:
        data = sd["data"]
        if data.shape[1] != self.width or data.shape[0] > self.capacity:
            raise ValueError(f"replay memory in checkpoint has shape {tuple(data.shape)}, expected (≤{self.capacity}, {self.width})")
        self.data.zero_()
        self.data[: data.shape[0]] = data
        self.pos, self.size = int(sd["pos"]), int(sd["size"])
        self.n_added, self.n_filtered = int(sd["n_added"]), int(sd["n_filtered"])
        self._last = None if self.size == 0 else self._np[(self.pos - 1) % self.capacity].copy()
