"""Reporting outside Blender. Functions that report take ``report=console.report``, with the
signature of an operator's ``self.report(kinds, message)``: so operators, the command line and
tests share them."""

import sys


def report(kinds, message):
    """Print ``message``: warnings and errors to stderr, the rest to stdout."""
    stream = sys.stderr if set(kinds) & {'WARNING', 'ERROR'} else sys.stdout
    print(message, file=stream, flush=True)


def quiet(_kinds, _message):
    """A ``report`` that says nothing."""
