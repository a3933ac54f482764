"""Writing results so that nothing already written is lost or half-written.

Whole files go to a temporary file in the same directory and are renamed over the target
(``os.replace`` is atomic on POSIX). Row streams are JSON lines appended one whole line per write
and flushed, so an interrupted run leaves complete rows only; ``read_jsonl`` skips a torn last
line and reports it, so a rerun can resume from what is there.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import time

import numpy as np

from slam_gym.atomic_file import write_atomically
from slam_gym.validation import excerpt


def write_atomic(path: str, data: bytes | str) -> None:
    """Replace ``path`` with ``data`` (``slam_gym.atomic_file``)."""
    write_atomically(path, data)


def write_json(path: str, obj) -> None:
    write_atomic(path, json.dumps(obj, indent=2, default=_plain) + "\n")


def write_csv(path: str, rows: list[dict]) -> None:
    buf = io.StringIO()
    if rows:
        fields = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(buf, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    write_atomic(path, buf.getvalue())


def write_png(path: str, rgb: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(np.asarray(rgb)[..., ::-1]))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    write_atomic(path, buf.tobytes())


def save_figure(path: str, draw, figsize=(6.4, 4.2), ncols: int = 1) -> None:
    """Draw with ``draw(ax)`` (a list of axes when ``ncols > 1``) on an off-screen matplotlib figure
    and write it as PNG atomically, so a figure is never left half-written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, ncols, figsize=figsize)
    try:
        draw(ax)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=120)
    finally:
        plt.close(fig)
    write_atomic(path, buf.getvalue())


def append_jsonl(path: str, row: dict) -> None:
    """Append one row as one whole JSON line, synced to disk. A full or read-only disk raises
    ``ResultsError`` with one line naming the file; the rows already written stay intact (a torn
    last line is dropped by the next ``read_jsonl``)."""
    line = json.dumps(row, default=_plain) + "\n"
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "a+b") as fh:
            # A write interrupted just before its newline leaves a complete last row: end it
            # first, so the new row does not glue onto it.
            if fh.tell() > 0:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    fh.write(b"\n")
            fh.write(line.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise ResultsError(f"{path}: cannot append a result ({exc.strerror or exc}); the rows written so far are kept") from None


class ResultsError(RuntimeError):
    """A results file that cannot be read or written; the message names the file (and line)."""


def read_jsonl(path: str, required: tuple[str, ...] = ()) -> list[dict]:
    """Rows of a JSON-lines file (LF or CRLF line ends). A torn final line (an interrupted write)
    is dropped and cut off the file at its exact byte offset; any other bad line (not JSON, not
    UTF-8, not an object, or lacking a ``required`` field) raises ``ResultsError`` naming the file
    and line, quoting at most a short escaped excerpt."""
    if not os.path.exists(path):
        return []
    with open(path, "rb") as fh:
        data = fh.read()
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()  # the newline that ends the last row
    rows, offset = [], 0
    for k, raw in enumerate(lines):
        last = k == len(lines) - 1
        try:
            row = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            if last and not data.endswith(b"\n"):
                print(f"{path}: dropping a torn last line (interrupted write)", file=sys.stderr)
                _truncate_last_line(path, offset)
                break
            why = "not UTF-8" if isinstance(exc, UnicodeDecodeError) else "not JSON"
            raise ResultsError(f"{path}:{k + 1}: corrupt results line ({why}): {excerpt(raw)}") from None
        if not isinstance(row, dict):
            raise ResultsError(f"{path}:{k + 1}: a results line must be a JSON object, got {excerpt(raw)}")
        missing = [f for f in required if f not in row]
        if missing:
            raise ResultsError(f"{path}:{k + 1}: results line lacks {', '.join(missing)}")
        rows.append(row)
        offset += len(raw) + 1
    return rows


def _truncate_last_line(path: str, size: int) -> None:
    with open(path, "r+b") as fh:
        fh.truncate(size)


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


class Progress:
    """A one-line progress bar on stderr (only the final line when stderr is not a terminal)."""

    def __init__(self, total: int, label: str = "", stream=sys.stderr):
        self.total, self.label, self.stream = max(int(total), 1), label, stream
        self.done, self.start = 0, time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.stream.isatty() and self.done < self.total:
            return
        width = 30
        filled = int(width * min(self.done, self.total) / self.total)
        elapsed = time.perf_counter() - self.start
        eta = elapsed / self.done * (self.total - self.done) if self.done else 0.0
        self.stream.write(
            f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}"
            f" {elapsed:6.1f}s elapsed, {eta:6.1f}s left"
        )
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()
