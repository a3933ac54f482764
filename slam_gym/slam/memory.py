"""Feature memory with freshness functions and a cap (Kahn & Mazor 2002, section IV).

Our reading of the paper:
- "When a feature is added to our memory, it is assigned a freshness function with probability p."
  A feature *with* a freshness function can decay and be forgotten. A feature *without* one is
  permanent: it never decays and is never forgotten. This is what makes the paper's remark hold
  that "since only a random fraction of features are given freshness functions, the map loses some of
  its detail, but will retain its general shape": the permanent features keep the shape.
- Freshness decays with time since the feature was last observed and returns to its peak (1.0) when
  it is observed again; a feature "revisited many times" reflects its robustness: its decay time
  constant grows with the number of *visits*, tau = tau0 * (1 + reinforcement * (n_visits - 1)),
  f(t) = exp(-(t - t_last) / tau). A visit is a re-observation after at least ``visit_gap`` scans
  unseen: a robot passing by sees a feature in every scan for a hundred steps, and counting scans
  would make every feature permanent in practice.
- Below ``threshold`` a feature is *eligible* for forgetting. Forgetting happens only when the memory
  limit is reached: when admitting k new features would exceed it, the stalest eligible features
  (lowest freshness) are forgotten, as many as needed and no more.
- Permanent features may fill at most ``(1 - p) * limit`` slots (rounded down). A feature drawn
  permanent when that share is full gets a freshness function instead. The paper wants "the areas
  the robot has most recently explored" to be "the freshest and most densely mapped", while older regions are
  "still kept in memory, much more sparsely". Without this share, a tour that sees more than
  limit / (1 - p) features fills the memory with permanent ones: nothing new can be mapped and the robot
  is blind wherever it goes next. (Measured on the office tour with p = 0.5 and a limit of 80: 69 of the 80
  slots were permanent and kidnaps into the corridor went undetected.)
- The limit is never exceeded: if not enough features are eligible, fewer new features are admitted
  (the caller decides which, e.g. the nearest observations). With p = 0 the share is the whole limit, and
  a full memory admits nothing new: that is the documented consequence of permanent features.
"""

from __future__ import annotations

import math

import numpy as np


class FeatureMemory:
    def __init__(self, limit: int | None, freshness_probability: float, tau: float = 200.0,
                 reinforcement: float = 0.5, threshold: float = 0.2, visit_gap: int = 20):
        self.limit = limit
        self.p = float(freshness_probability)
        self.tau = float(tau)
        self.reinforcement = float(reinforcement)
        self.threshold = float(threshold)
        self.visit_gap = int(visit_gap)
        self.n_visits = np.zeros(0, dtype=np.int64)
        self.has_freshness = np.zeros(0, dtype=bool)
        self.last_seen = np.zeros(0, dtype=np.int64)
        self.n_seen = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.has_freshness)

    def add(self, k: int, step: int, rng: np.random.Generator) -> None:
        """Register k new features (observed once, at ``step``); draws their freshness functions."""
        fresh = rng.random(k) < self.p
        if self.limit is not None:
            room = int(math.floor((1.0 - self.p) * self.limit + 1e-9)) - int((~self.has_freshness).sum())
            drawn_permanent = np.flatnonzero(~fresh)
            fresh[drawn_permanent[max(room, 0):]] = True  # past the permanent share
        self.has_freshness = np.concatenate([self.has_freshness, fresh])
        self.last_seen = np.concatenate([self.last_seen, np.full(k, step, dtype=np.int64)])
        self.n_seen = np.concatenate([self.n_seen, np.ones(k, dtype=np.int64)])
        self.n_visits = np.concatenate([self.n_visits, np.ones(k, dtype=np.int64)])

    def observed(self, idx, step: int) -> None:
        idx = np.asarray(idx, dtype=np.intp)
        self.n_visits[idx] += (step - self.last_seen[idx]) >= self.visit_gap
        self.last_seen[idx] = step
        self.n_seen[idx] += 1

    def freshness(self, step: int) -> np.ndarray:
        """Current freshness of every feature; +inf for permanent ones (no freshness function)."""
        tau = self.tau * (1.0 + self.reinforcement * (self.n_visits - 1))
        f = np.exp(-(step - self.last_seen) / tau)
        return np.where(self.has_freshness, f, np.inf)

    def remove(self, idx) -> None:
        keep = np.ones(len(self), dtype=bool)
        keep[np.asarray(idx, dtype=np.intp)] = False
        self.has_freshness = self.has_freshness[keep]
        self.last_seen = self.last_seen[keep]
        self.n_seen = self.n_seen[keep]
        self.n_visits = self.n_visits[keep]

    def admit(self, k: int, step: int, protect=None) -> tuple[np.ndarray, int]:
        """Make room for k new features.

        Returns (indices to forget, number of new features that may be added). ``protect``: indices
        that must not be forgotten now (e.g. features paired in this very scan).
        """
        n = len(self)
        if self.limit is None or n + k <= self.limit:
            return np.zeros(0, dtype=np.intp), k
        need = n + k - self.limit
        f = self.freshness(step)
        eligible = self.has_freshness & (f < self.threshold)
        if protect is not None and len(protect):
            eligible[np.asarray(protect, dtype=np.intp)] = False
        cand = np.flatnonzero(eligible)
        cand = cand[np.argsort(f[cand], kind="stable")]
        forget = np.sort(cand[:need])
        # If memory was already over the limit (it never is when built through here), admit nothing.
        admitted = max(0, min(k, self.limit - (n - len(forget))))
        return forget, admitted
