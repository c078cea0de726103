"""``python -m uav_camera_array``: the same command line as ``uav-camera-array``."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
