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

The same scans also weigh the features the filter followed when the watch began, those seen at
least ``FOLLOWED_SEEN`` times (``KidnapConfig.watch_misses``; through a camera narrower than a
full turn: all around, the features behind walls are predicted in view wherever the robot is). Where the pose is right and
nothing hides them, they are seen again. A scan misses one when the map predicts it well inside
the view (``INNER_RANGE``, ``INNER_FOV`` of the sensor's range and field of view, by ``INNER_SD``
standard deviations of its predicted range and bearing), nothing pairs with it, and no unpaired
observation lies inside its new-feature gate (a pose a little off leaves one beside it). A robot
carried off keeps missing them, scan after scan, from the place it believes it is in, while
what it sees instead is mapped anew; a corner or an occluding wall hides one now and then, and
a pose gone uncertain widens its predictions past the margins. Enough misses in one watch lose
track (``FeatureSLAM``), and the watch then goes on proving its scans against the map as it
was, for the relocation.
"""

from __future__ import annotations

import numpy as np

from .relocation import MapIndex
from .relocation_session import distinct_points, merge_scans, scan_in_world

# A followed feature is missed only where the map predicts it well inside the view: within this
# share of the sensor's range and of its field of view (a narrow camera's edge, and the far end
# of its range, lose features to a small pose error), by this many SD of its predicted range and
# bearing (an uncertain pose may have it outside).
INNER_RANGE = 0.8
INNER_FOV = 0.7
INNER_SD = 2.0
# Only features seen at least this often are weighed: clutter paired once by chance is not a
# feature the sensor will see again.
FOLLOWED_SEEN = 5


class ThinScanWatch:
    """The scans since a thin scan lost every followed feature, and the map as it was then.

    Attributes: ``since`` (the step the watch began; features born from then on are not in
    ``index``), ``index`` (``relocation.MapIndex`` of the map then), ``scans`` (kept scans,
    ``relocation_session.scan_in_world``), ``followed`` (handles of the features followed when
    it began), ``misses`` (their misses so far, ``count_misses``). ``active`` while watching.
    """

    def __init__(self, length: int, merge_radius: float):
        self.length = length
        self.merge_radius = merge_radius
        self.stop()

    @property
    def active(self) -> bool:
        return self.since is not None

    def start(self, step: int, index: MapIndex, followed=()) -> None:
        self.stop()
        self.since, self.index = step, index
        self.followed = np.asarray(followed, dtype=np.int64)

    def stop(self) -> None:
        self.since, self.index, self.scans, self._proved_with = None, None, [], 0
        self.followed, self.misses = np.zeros(0, dtype=np.int64), 0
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

    def count_misses(self, handles, zhat, zhat_sd, assoc, near, max_range: float, fov: float) -> int:
        """Add the misses of one scan (module docstring) to ``misses`` and return them.

        ``handles`` (n,) of the mapped features, ``zhat`` (n, 2) their predicted [range, bearing]
        and ``zhat_sd`` (n, 2) its SD (from the pose's and the features' uncertainty: a feature
        counts only if it lies inside by ``INNER_SD`` of them), ``assoc`` (m,) the scan's pairings
        (map index or -1), ``near`` (m, n) bool: observation inside the feature's new-feature
        gate. Nothing counts through a sensor that sees all around (``fov`` of a full turn): the
        features behind its walls are predicted inside its view wherever it is, and its scans
        are thin only where the map holds little (under a memory cap, in a room the map has
        forgotten, a feature hidden behind the robot would be missed scan after scan)."""
        if not len(self.followed) or near is None or fov >= 2.0 * np.pi:
            return 0
        idx = np.flatnonzero(np.isin(handles, self.followed))
        inner = zhat[idx, 0] + INNER_SD * zhat_sd[idx, 0] <= INNER_RANGE * max_range
        inner &= np.abs(zhat[idx, 1]) + INNER_SD * zhat_sd[idx, 1] <= 0.5 * INNER_FOV * fov
        hit = np.isin(idx, assoc[assoc >= 0])
        beside = near[assoc < 0][:, idx].any(axis=0)
        n = int(np.count_nonzero(inner & ~hit & ~beside))
        self.misses += n
        return n

    def merged(self, pose):
        """The kept scans merged, in the robot frame at ``pose`` (``relocation_session.merge_scans``)."""
        return merge_scans(self.scans, pose, self.merge_radius)
