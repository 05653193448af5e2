"""Files written so that a crash or a Ctrl-C never leaves them half written."""

import io
import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import Any


def atomic_write(
    path: str | pathlib.Path | io.BufferedIOBase, write: Callable[[Any], None], suffix: str | None = None
) -> None:
    """
    Write a file so that a crash or a Ctrl-C never leaves it half written: ``write`` fills a temporary file in the
    same folder, which then replaces ``path`` in one step. A file object is passed to ``write`` as it is.

    :param path: where to write (SB3's convention: ``suffix`` is added when the path has none)
    :param write: function that writes the content to the file object it is given (it may close it)
    :param suffix: extension added to a path that has none
    """
    if not isinstance(path, (str, os.PathLike)):
        write(path)
        return
    path = pathlib.Path(path)
    if path.suffix == "" and suffix:
        path = pathlib.Path(f"{path}.{suffix}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        with open(tmp_name, "rb") as written:
            os.fsync(written.fileno())
        # The temporary file is private (0600): give it the permissions of the file it replaces, else the usual ones
        os.chmod(tmp_name, _permissions(path))
        os.replace(tmp_name, path)
    except BaseException:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise


def _permissions(path: pathlib.Path) -> int:
    """The mode of ``path`` if it exists, else that of a file the process creates (0666 less the umask)."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask
