"""Write-then-rename, so that no reader ever sees a half-written file."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from drivefiles._errors import DriveFileError, FileAccessError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is synced and renamed to ``path``.

    On any exception the temporary file is removed, ``path`` is left as it was, and the
    folders made for it are removed again where they are still empty. A file-layer error
    from the body that names the temporary is raised again naming ``path``: a writer names
    the file it was given, and the user asked for ``path``.

    Parameters
    ----------
    path
        The file to write in the end; its folder is made if missing.

    Raises
    ------
    FileAccessError
        If the folder cannot be made or written, or ``path`` is a folder.
    """
    target = Path(path)
    if target.is_dir():
        raise FileAccessError(f"{target}: cannot write: it is a folder")
    made = []  # the folders this call makes, deepest first
    folder = target.parent
    while not folder.exists():
        made.append(folder)
        folder = folder.parent
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part",
                                        dir=target.parent)
    except OSError as exc:
        raise FileAccessError(f"{target}: cannot write: {exc.strerror or exc}") from exc
    os.close(handle)
    temporary = Path(name)
    # mkstemp creates 0600; a drive file must be readable like any file the user writes.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)
    renamed = False
    try:
        try:
            yield temporary
        except DriveFileError as error:
            if str(temporary) not in str(error):
                raise
            raise type(error)(str(error).replace(str(temporary), str(target))) from None
        with open(temporary, "rb+") as written:
            os.fsync(written.fileno())
        try:
            os.replace(temporary, target)
        except OSError as exc:
            raise FileAccessError(f"{target}: cannot write: {exc.strerror or exc}") from exc
        renamed = True
    finally:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        if not renamed:
            for empty in made:
                try:
                    empty.rmdir()
                except OSError:  # something else is in it now: it stays, and so do its parents
                    break
