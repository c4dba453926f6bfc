"""The one exception SwordBlock raises about the user's data."""


class SwordBlockError(Exception):
    """A problem with the user's scene, files or settings, worded for the user."""
