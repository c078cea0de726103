"""Shim for colcon's ament_python build; all metadata lives in pyproject.toml."""

from glob import glob

from setuptools import setup

PACKAGE = "uav_camera_array"

setup(
    python_requires=">=3.10",
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/calib", glob("calib/*.yaml")),
        # The demo's sample recording (bags/README.md): `uav-camera-array demo` finds it
        # under <prefix>/share/uav_camera_array/bags after `pip install .` or colcon.
        (f"share/{PACKAGE}/bags", glob("bags/README.md")),
        (f"share/{PACKAGE}/bags/sample", glob("bags/sample/*.*")),
        (f"share/{PACKAGE}/bags/sample/calib", glob("bags/sample/calib/*.yaml")),
        # Node executables: `ros2 run uav_camera_array <name>` looks in lib/<package>/.
        (f"lib/{PACKAGE}", glob("nodes/*")),
    ],
)
