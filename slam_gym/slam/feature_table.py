"""What the feature CML knows of each mapped feature besides its EKF estimate, in one table whose
rows stay index-aligned with the EKF's features.

Per feature: a stable integer handle (never reused, so callers can follow a feature across steps
and compare it with their ground truth), the simulator id it was created from (only with
``association="known"``, the first paper's baseline; -1 otherwise), the scans that should have
seen it again and did not (clutter removal), the step it was born and the sensor-noise scale the
filter had learnt then (``noise_adaptation``; the duplicate merger re-tests features born under
a smaller one), its bar estimates (``bars.BarMap``) and its freshness
bookkeeping (``memory.FeatureMemory``).
"""

from __future__ import annotations

import numpy as np

from .bars import BarMap
from .config import MemoryConfig
from .feature_columns import FeatureColumns
from .memory import FeatureMemory


class FeatureTable(FeatureColumns):
    """Rows of ``handles``, ``true_ids``, ``misses``, ``born`` and ``noise_scale``, with ``bars``
    and ``memory`` kept in step."""

    COLUMNS = (("handles", np.int64), ("true_ids", np.int64), ("misses", np.int64), ("born", np.int64),
               ("noise_scale", np.float64))

    def __init__(self, memory: MemoryConfig):
        super().__init__()
        self.bars = BarMap()
        self.memory = FeatureMemory(memory)
        self.next_handle = 0

    def add(self, bar_angle, bar_angle_var, bar_length, bar_length_var, true_ids, step: int,
            rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        """Rows for k new features (first seen at ``step``, while the filter scaled the sensor
        noise by ``noise_scale``, ``noise_adaptation.SensorNoiseScale``), in the order the EKF
        added them."""
        k = len(true_ids)
        self.bars.add(bar_angle, bar_angle_var, bar_length, bar_length_var)
        self.memory.add(k, step, rng)
        self._append(k, handles=np.arange(self.next_handle, self.next_handle + k), true_ids=true_ids, misses=0,
                     born=step, noise_scale=noise_scale)
        self.next_handle += k

    def remove(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """Remove rows ``idx`` everywhere. Returns the removed handles and the index remap
        (old row -> new row, -1 for removed)."""
        handles = self.handles
        self.bars.remove(idx)
        self.memory.remove(idx)
        keep = super().remove(idx)
        remap = np.cumsum(keep) - 1
        remap[~keep] = -1
        return handles[~keep], remap
