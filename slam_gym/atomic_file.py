"""Writing a file so that a reader never sees it half-written and a failure loses nothing.

The bytes go to a temporary file in the target's directory (created exclusively, with the
permissions a plain ``open`` would give: the umask applies), are synced to disk, and the file is
renamed over the target (``os.replace``, atomic on POSIX). On any failure the temporary file is
removed and an existing target is left as it was. A target that exists and is not a regular
file (a symlink, a device, a FIFO, a directory) is refused: renaming over it would replace the link
or the device node itself, not write where it points. Every writer of whole files in the package and
in ``agents`` goes through ``write_atomically``.
"""

from __future__ import annotations

import os
import secrets
import stat
from typing import BinaryIO, Callable


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], None] | bytes | str) -> None:
    """Replace ``path`` with what ``write`` produces: bytes, text (UTF-8), or a function that
    writes to the binary file it is given. The directory is created if missing."""
    path = os.fspath(path)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and not stat.S_ISREG(mode):
        kind = "a symlink" if stat.S_ISLNK(mode) else "a directory" if stat.S_ISDIR(mode) else "a special file"
        raise ValueError(f"{path} is {kind}, not a regular file: refusing to replace it")
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = os.path.join(directory, f".tmp-{os.getpid()}-{secrets.token_hex(8)}-{os.path.basename(path)}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(write):
                write(fh)
            else:
                fh.write(write.encode("utf-8") if isinstance(write, str) else write)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
