"""The root of the package's error classes.

Each module has its own error class (``CalibrationError``, ``CsvError``,
``ConfigError``, ...) carrying a message a user can act on, naming the file,
field, parameter or topic. They all derive from :class:`UserError`, which the
command line prints as one line (``uav-camera-array: <message>``) and exits 2.
"""

from __future__ import annotations


class UserError(Exception):
    """Bad input the user can fix; the message is one line naming what is wrong."""
