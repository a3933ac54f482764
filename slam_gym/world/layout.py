"""Building layouts: wall segments, named rooms and a start pose, and their text file format.

Layout file format (``.layout``, UTF-8 text, one statement per line, ``#`` starts a comment)::

    name   office                 # optional, a single word
    wall   x1 y1 x2 y2            # a wall centre line in metres (at least one)
    room   name x0 y0 x1 y1       # optional axis-aligned room rectangle (connectivity, coverage)
    start  x y theta              # optional robot start pose (m, m, rad); default: first room centre

Walls are static pymunk segments of thickness ``WorldConfig.wall_thickness``. The outer walls
must enclose every room; the building is the bounding box of the walls. A bad file raises
``ValueError`` naming the file and the line. Without ``start`` or ``room`` the robot starts at
the reachable point nearest the building's centre.

Limits (checked when a layout is made or loaded): at most ``MAX_WALLS`` walls, coordinates within
``MAX_COORDINATE`` m of the origin, a building at most ``MAX_EXTENT`` m on a side and at least
``MIN_EXTENT`` m on each; names (of the layout and its rooms) are single words without ``#``, so
that ``save_layout`` and ``load_layout`` round-trip. A 100 m x 100 m floor of a few thousand
walls builds in seconds.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from slam_gym import validation as check
from slam_gym.atomic_file import write_atomically

MAX_WALLS = 5000
MAX_COORDINATE = 1e4  # m
MAX_EXTENT = 200.0  # m, the building's bounding box on either side
MIN_EXTENT = 0.5  # m


def _check_name(kind: str, name) -> str:
    if not isinstance(name, str) or not name or any(ch.isspace() for ch in name) or "#" in name:
        raise ValueError(f"{kind} name {check.excerpt(str(name))!r} must be one word without spaces or '#'")
    return name


@dataclass(frozen=True)
class Room:
    name: str
    x0: float
    y0: float
    x1: float
    y1: float

    def __post_init__(self) -> None:
        _check_name("room", self.name)
        for name in ("x0", "y0", "x1", "y1"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))


@dataclass(frozen=True)
class Layout:
    """A building: wall centre lines ``walls`` (N, 4), rooms and a start pose."""

    walls: np.ndarray
    rooms: tuple[Room, ...] = ()
    start: tuple[float, float, float] | None = None
    name: str = "custom"
    _bounds: tuple[float, float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _check_name("layout", self.name)
        walls = np.asarray(self.walls, dtype=float)
        if walls.ndim != 2 or walls.shape[1] != 4 or len(walls) == 0:
            raise ValueError(f"layout {self.name!r}: walls must be an (N, 4) array with N >= 1")
        if len(walls) > MAX_WALLS:
            raise ValueError(f"layout {self.name!r}: {len(walls)} walls; at most {MAX_WALLS}")
        if not np.all(np.isfinite(walls)):
            raise ValueError(f"layout {self.name!r}: wall coordinates must be finite")
        if np.abs(walls).max() > MAX_COORDINATE:
            raise ValueError(f"layout {self.name!r}: wall coordinates must lie within {MAX_COORDINATE:g} m of the origin")
        if np.any(np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1]) <= 0):
            raise ValueError(f"layout {self.name!r}: a wall has zero length")
        walls.setflags(write=False)
        object.__setattr__(self, "walls", walls)
        xs, ys = walls[:, [0, 2]], walls[:, [1, 3]]
        bounds = (xs.min(), ys.min(), xs.max(), ys.max())
        width, height = bounds[2] - bounds[0], bounds[3] - bounds[1]
        if max(width, height) > MAX_EXTENT or min(width, height) < MIN_EXTENT:
            raise ValueError(f"layout {self.name!r}: the walls span {width:.3g} m x {height:.3g} m; a building must be "
                             f"{MIN_EXTENT:g} to {MAX_EXTENT:g} m on each side")
        object.__setattr__(self, "_bounds", bounds)
        if self.start is not None:
            try:
                start = tuple(check.number(f"start[{k}]", v) for k, v in enumerate(self.start))
            except TypeError:
                start = ()
            if len(start) != 3:
                raise ValueError(f"layout {self.name!r}: start must be (x, y, theta)")
            if not (bounds[0] < start[0] < bounds[2] and bounds[1] < start[1] < bounds[3]):
                raise ValueError(f"layout {self.name!r}: start {start[:2]} is outside the building {bounds}")
            object.__setattr__(self, "start", start)
        if self.start is None and self.rooms:
            cx, cy = self.rooms[0].center
            object.__setattr__(self, "start", (cx, cy, 0.0))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the walls: the building's outline."""
        return self._bounds


# A building of a thousand rooms and walls is a few hundred kilobytes of text.
MAX_LAYOUT_BYTES = 16 << 20


def load_layout(path: str | os.PathLike) -> Layout:
    """Read a ``.layout`` file (format in the module docstring); one of more than
    ``MAX_LAYOUT_BYTES`` characters is refused, having read no more than that."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read(MAX_LAYOUT_BYTES + 1)
        if len(text) > MAX_LAYOUT_BYTES:
            raise ValueError(f"{path}: more than {MAX_LAYOUT_BYTES} characters, too large for a layout file")
        lines = text.split("\n")
    except OSError as exc:
        raise ValueError(f"cannot read layout file {path!r}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text layout file") from exc
    walls: list[list[float]] = []
    rooms: list[Room] = []
    start = None
    name = "".join("_" if ch.isspace() or ch == "#" else ch for ch in os.path.splitext(os.path.basename(path))[0]) or "custom"
    arity = {"wall": 4, "room": 5, "start": 3, "name": 1}
    for lineno, raw in enumerate(lines, start=1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens:
            continue
        where = f"{path}:{lineno}"
        keyword, args = tokens[0], tokens[1:]
        if keyword not in arity:
            raise ValueError(f"{where}: unknown statement '{check.excerpt(keyword, 20)}'; allowed: {', '.join(arity)}")
        if len(args) != arity[keyword]:
            raise ValueError(f"{where}: {keyword!r} takes {arity[keyword]} values, got {len(args)}")
        if keyword == "name":
            name = args[0]
            continue
        label = None
        if keyword == "room":
            label, args = args[0], args[1:]
        try:
            values = [float(a) for a in args]
        except ValueError:
            raise ValueError(f"{where}: {keyword!r} values must be numbers, got '{check.excerpt(' '.join(args))}'") from None
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{where}: {keyword!r} values must be finite")
        if keyword == "wall":
            if values[:2] == values[2:]:
                raise ValueError(f"{where}: wall has zero length")
            walls.append(values)
        elif keyword == "room":
            x0, y0, x1, y1 = values
            if x1 <= x0 or y1 <= y0:
                raise ValueError(f"{where}: room needs x0 < x1 and y0 < y1")
            rooms.append(Room(label, x0, y0, x1, y1))
        else:
            start = tuple(values)
    if not walls:
        raise ValueError(f"{path}: a layout needs at least one 'wall' line")
    try:
        return Layout(walls=np.array(walls), rooms=tuple(rooms), start=start, name=name)
    except ValueError as exc:  # a limit of the whole building: name the file
        raise ValueError(f"{path}: {exc}") from None


def save_layout(layout: Layout, path: str | os.PathLike) -> None:
    """Write ``layout`` in the text format, atomically (temp file, then rename)."""
    path = os.fspath(path)
    lines = ["# slam_gym layout", f"name {layout.name}"]
    lines += ["wall " + " ".join(repr(float(v)) for v in w) for w in layout.walls]
    lines += [
        f"room {r.name} " + " ".join(repr(float(v)) for v in (r.x0, r.y0, r.x1, r.y1)) for r in layout.rooms
    ]
    if layout.start is not None:
        lines.append("start " + " ".join(repr(float(v)) for v in layout.start))
    write_atomically(path, "\n".join(lines) + "\n")


def wall_with_doors(
    x0: float, y0: float, x1: float, y1: float, doors: tuple[tuple[float, float], ...] = ()
) -> list[list[float]]:
    """An axis-aligned or slanted wall from (x0, y0) to (x1, y1) with door gaps.

    ``doors`` are ``(centre, width)`` pairs measured in metres along the wall from its start.
    """
    length = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    cuts = sorted((c - w / 2, c + w / 2) for c, w in doors)
    pieces, pos = [], 0.0
    for lo, hi in cuts:
        lo, hi = max(lo, 0.0), min(hi, length)
        if lo > pos + 1e-9:
            pieces.append((pos, lo))
        pos = max(pos, hi)
    if pos < length - 1e-9:
        pieces.append((pos, length))
    return [[x0 + ux * a, y0 + uy * a, x0 + ux * b, y0 + uy * b] for a, b in pieces]
