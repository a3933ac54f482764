"""Kidnap evidence from thin scans by place recognition: after a scan too thin to judge alone lost
every feature it followed, the scans that follow are proved against the map as it was then
(Kahn & Mazor 2002, section III-C: guess and proof, here run while the filter keeps tracking).

A narrow camera sees one or two features a scan. A kidnap then shows as one scan that pairs
nothing though features were followed, and the filter goes on mapping what it sees from the pose
it wrongly believes (the features it follows next are its own new ones, so no later scan misses
anything). The same thin miss happens tens of times an episode without a kidnap (a feature hidden
behind a corner, one leaving the view), so it cannot stop the filter. Instead the watch keeps the
scans from that one on, in the filter's own frame (right relative to each other either way), and
proves them merged against the map *as it was* when the miss happened, with the filter's pose
proved alongside (``relocation.relocate``). Once they hold enough distinct points, a proof away
from the filter's pose that beats it is a kidnap seen through a narrow camera: the filter
relocates there and removes the features it mapped since the miss. A scan pairing a feature
mapped before the miss (the filter is where it believes), a proof at the filter's pose, or
``KidnapConfig.watch_scans`` steps end the watch.
"""

from __future__ import annotations

import numpy as np

from .relocation import MapIndex
from .relocation_session import distinct_points, merge_scans, scan_in_world


class ThinScanWatch:
    """The scans since a thin scan lost every followed feature, and the map as it was then.

    Attributes: ``since`` (the step the watch began; features born from then on are not in
    ``index``), ``index`` (``relocation.MapIndex`` of the map then), ``scans`` (kept scans,
    ``relocation_session.scan_in_world``). ``active`` while watching.
    """

    def __init__(self, length: int, merge_radius: float):
        self.length = length
        self.merge_radius = merge_radius
        self.stop()

    @property
    def active(self) -> bool:
        return self.since is not None

    def start(self, step: int, index: MapIndex) -> None:
        self.stop()
        self.since, self.index = step, index

    def stop(self) -> None:
        self.since, self.index, self.scans, self._proved_with = None, None, [], 0
        self._points = np.zeros((0, 2))  # the kept scans' distinct points (``distinct_points``)

    def expired(self, step: int) -> bool:
        return self.active and step - self.since >= self.length

    def add(self, z, attrs, R, pose) -> None:
        """Keep a scan (m, 2) [range, bearing] with bars (m, 2) and noise ``R`` taken at the
        estimated ``pose``."""
        if len(z):
            scan = scan_in_world(z, attrs, R, pose)
            self.scans.append(scan)
            # The kept points are distinct already: only the new ones are tested against them.
            points = np.vstack([self._points, scan[0]])
            self._points = points[distinct_points(points, self.merge_radius, distinct=len(self._points))]

    def ready(self, need: int) -> bool:
        """Whether the kept scans hold at least ``need`` distinct points, and more than at the
        last proof (a proof on the same points would say the same). The points are counted
        oldest first; ``merged`` keeps the newest of each cluster, so its count may differ by
        one where clusters chain."""
        n = len(self._points)
        if n < need or n <= self._proved_with:
            return False
        self._proved_with = n
        return True

    def merged(self, pose):
        """The kept scans merged, in the robot frame at ``pose`` (``relocation_session.merge_scans``)."""
        return merge_scans(self.scans, pose, self.merge_radius)
