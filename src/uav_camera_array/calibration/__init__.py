"""Camera calibration: file formats (``io``), intrinsics, surveyed extrinsics, self-calibration."""
