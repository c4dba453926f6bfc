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
