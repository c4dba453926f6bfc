"""Atomic file writes: a file is either the old one or the complete new one, never half."""

import contextlib
import os
import stat
import tempfile

from .errors import SwordBlockError


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one step.

    On an exception the temporary file is removed and ``path`` stays as it was. The
    temporary name keeps ``path``'s extension, so writers that add one (numpy) do not.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    stem, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{ext}", dir=folder)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file a normal mode
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path, data):
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def save_figure(fig, path, *, format="png"):
    """Save the matplotlib figure ``fig`` to ``path`` atomically (``format``: as savefig's)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=format)


# ---------------------------------------------------------------- checks before writing

def check_writable(path, option):
    """Raise SwordBlockError, naming ``option`` (such as "--out"), unless the file ``path``
    can be written by ``atomic_path``: not a folder, not a read-only file, and its folder
    writable (missing folders are created, so the nearest existing one must be). Commands
    call it for every output before they read or compute anything."""
    path = os.path.abspath(os.fspath(path))
    if os.path.isdir(path):
        raise SwordBlockError(f"{option} {path} is a folder, not a file")
    if os.path.lexists(path) and not _writable(path):
        raise SwordBlockError(f"{option} {path} is read-only")
    _check_folder_of(path, option)


def check_folder(folder, option, names=()):
    """Raise SwordBlockError, naming ``option``, unless files ``names`` can be written into
    ``folder`` (created when missing): it is not a file, it is writable, and none of the
    named files in it is read-only or a folder."""
    folder = os.path.abspath(os.fspath(folder))
    if os.path.lexists(folder) and not os.path.isdir(folder):
        raise SwordBlockError(f"{option} {folder} is a file, not a folder")
    if not os.path.isdir(folder):
        _check_folder_of(folder, option)
        return
    if not _writable(folder, folder=True):
        raise SwordBlockError(f"{option} {folder}: the folder is read-only")
    for name in names:
        check_writable(os.path.join(folder, name), f"{option} {folder}:")


def _check_folder_of(path, option):
    parent = os.path.dirname(path)
    while not os.path.lexists(parent) and os.path.dirname(parent) != parent:
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise SwordBlockError(f"{option} {path}: {parent} is a file, not a folder")
    if not _writable(parent, folder=True):
        raise SwordBlockError(f"{option} {path}: the folder {parent} is read-only")


def _writable(path, *, folder=False):
    """Writable by this process, and not marked read-only for everyone (a file or folder
    without any write permission is refused even where the superuser could write it)."""
    mode = os.W_OK | (os.X_OK if folder else 0)
    try:
        marked = stat.S_IMODE(os.stat(path).st_mode) & 0o222
    except OSError:
        return False
    return bool(marked) and os.access(path, mode)
