"""(being written)"""

CLASSES = ()
