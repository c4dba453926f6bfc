"""Reporting outside Blender. Functions that report take ``report=console.report``, with the
signature of an operator's ``self.report(kinds, message)``: so operators, the command line and
tests share them.

On the command line standard output carries a command's results only (see cli.py), so what
the steps report (progress, notes, warnings) goes to standard error."""

import contextlib
import os
import sys


def report(kinds, message):
    """Print ``message`` (any kind: info, warning, error) to stderr."""
    print(message, file=sys.stderr, flush=True)


def quiet(_kinds, _message):
    """A ``report`` that says nothing."""


def figures(values, as_json):
    """Print a benchmark's ``values``: one JSON object (``as_json``), else a line each."""
    import json
    if as_json:
        print(json.dumps(values), flush=True)
        return
    for key, value in values.items():
        if isinstance(value, float):
            value = f"{value:.1f}" if abs(value) >= 100 else f"{value:.4g}"
        print(f"{key:24s} {value}")


@contextlib.contextmanager
def silenced():
    """Keep what Blender writes to stdout and stderr (its "Read blend" and "Saved copy as
    .name.tmp.blend" lines, render and EGL lines, an operator's traceback) out of the output
    while the block runs: both file descriptors point at the null device, and so do
    ``sys.stdout`` and ``sys.stderr`` (where Blender prints a Python operator's traceback).
    Where the descriptors cannot be redirected the block runs with the Python streams alone
    redirected."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    try:
        saved = [(fd, os.dup(fd)) for fd in (1, 2)]
    except OSError:
        saved = []
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd, _ in saved:
            os.dup2(null, fd)
        with open(os.devnull, "w") as text, contextlib.redirect_stdout(text), \
                contextlib.redirect_stderr(text):
            yield
    finally:
        _flush_c_streams()
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


def _flush_c_streams():
    """fflush(NULL): C's buffered stdout (Blender's printf) is written before it is restored."""
    try:
        import ctypes
        libc = ctypes.CDLL(None) if os.name != "nt" else ctypes.CDLL("ucrtbase")
        libc.fflush(None)
    except (OSError, AttributeError, TypeError):
        pass
