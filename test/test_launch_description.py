"""``launch/pipeline.launch.py``: which nodes start, with which parameters and transforms.

The launch file's logic (arguments, the default calibration, the camera subset,
the split over several computers, one ``static_transform_publisher`` per camera)
runs here against minimal stand-ins for the five ``launch`` / ``launch_ros`` /
``ament_index_python`` names it uses; each stand-in records what it is given, so
the nodes the file asks for are checked without ROS. A Jazzy machine runs the
file for real through ``ros2 launch``.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from uav_camera_array.calibration.io import load_extrinsics

REPO = Path(__file__).resolve().parents[1]


class _Declare:
    def __init__(self, name, default_value="", description=""):
        self.name, self.default = name, default_value


class _Opaque:
    def __init__(self, function):
        self.function = function


class _Config:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


class _Node:
    def __init__(self, **kw):
        self.kw = kw

    @property
    def parameters(self) -> dict:
        """The parameters as the node would get them: files in order, then the dicts."""
        out: dict = {}
        for p in self.kw.get("parameters", []):
            if isinstance(p, dict):
                out.update(p)
            else:
                doc = yaml.safe_load(Path(p).read_text()) or {}
                for key in ("/**", self.kw["executable"]):
                    out.update((doc.get(key) or {}).get("ros__parameters") or {})
        return out


@pytest.fixture
def launch_file(tmp_path, monkeypatch):
    """The launch module and its ``_launch(**arguments)`` over a package share built from the repo."""
    share = tmp_path / "share"
    shutil.copytree(REPO / "config", share / "config")
    shutil.copytree(REPO / "calib", share / "calib")
    shutil.copytree(REPO / "bags" / "sample" / "calib", share / "bags" / "sample" / "calib")
    stubs = {
        "launch": types.ModuleType("launch"),
        "launch.actions": types.ModuleType("launch.actions"),
        "launch.substitutions": types.ModuleType("launch.substitutions"),
        "launch_ros": types.ModuleType("launch_ros"),
        "launch_ros.actions": types.ModuleType("launch_ros.actions"),
        "ament_index_python": types.ModuleType("ament_index_python"),
        "ament_index_python.packages": types.ModuleType("ament_index_python.packages"),
    }
    stubs["launch"].LaunchDescription = list
    stubs["launch.actions"].DeclareLaunchArgument = _Declare
    stubs["launch.actions"].OpaqueFunction = _Opaque
    stubs["launch.substitutions"].LaunchConfiguration = _Config
    stubs["launch_ros.actions"].Node = _Node
    stubs["ament_index_python.packages"].get_package_share_directory = lambda pkg: str(share)
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location(
        "pipeline_launch", REPO / "launch" / "pipeline.launch.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    entities = module.generate_launch_description()
    defaults = {e.name: e.default for e in entities if isinstance(e, _Declare)}
    (function,) = [e.function for e in entities if isinstance(e, _Opaque)]

    def run(**arguments: str) -> list[_Node]:
        unknown = set(arguments) - set(defaults)
        assert not unknown, f"not launch arguments: {unknown}"
        return function({**defaults, **arguments})

    return run, share


def _by_executable(nodes: list[_Node]) -> dict[str, list[_Node]]:
    out: dict[str, list[_Node]] = {}
    for n in nodes:
        out.setdefault(n.kw["executable"], []).append(n)
    return out


def test_a_bare_launch_runs_the_whole_graph_on_the_sample_calibration(launch_file):
    run, share = launch_file
    nodes = _by_executable(run())
    for exe in ("camera_capture", "detector", "associator", "tracker", "mavlink_uplink"):
        assert len(nodes[exe]) == 1, exe
        params = nodes[exe][0].parameters
        assert params["calib_dir"] == str(share / "bags" / "sample" / "calib")
        assert params["use_sim_time"] is False
    names = load_extrinsics(share / "bags" / "sample" / "calib" / "extrinsics.yaml")[1]
    tf = nodes["static_transform_publisher"]
    assert [n.kw["arguments"][-1] for n in tf] == [f"{c}_optical" for c in names]
    # The node's own file comes after the shared one, and the launch's values last.
    det = nodes["detector"][0].kw["parameters"]
    assert [Path(p).name for p in det[:-1]] == ["pipeline.yaml", "detector.yaml"]


def test_static_transforms_are_the_extrinsics_of_each_chosen_camera(launch_file):
    run, share = launch_file
    calib = share / "calib"
    frame, poses = load_extrinsics(calib / "extrinsics.yaml")
    chosen = list(poses)[::-1][:2]  # a reordered subset
    nodes = _by_executable(run(calib_dir=str(calib), cameras=",".join(chosen)))
    for exe in ("camera_capture", "detector", "associator", "tracker", "mavlink_uplink"):
        assert nodes[exe][0].parameters["cameras"] == chosen
        assert nodes[exe][0].parameters["calib_dir"] == str(calib)
    tf = nodes["static_transform_publisher"]
    assert len(tf) == len(chosen)
    for cam, n in zip(chosen, tf):
        args = n.kw["arguments"]
        value = dict(zip(args[::2], args[1::2]))
        assert value["--frame-id"] == frame and value["--child-frame-id"] == f"{cam}_optical"
        xyz = [float(value[k]) for k in ("--x", "--y", "--z")]
        q = [float(value[k]) for k in ("--qx", "--qy", "--qz", "--qw")]
        assert np.allclose(xyz, poses[cam].position, atol=1e-12)
        assert np.allclose(q, poses[cam].quaternion(), atol=1e-12)


def test_split_over_computers_starts_only_the_parts_asked_for(launch_file):
    run, share = launch_file
    cameras = run(station="false", uplink="false", tf="false", cameras="cam0")
    assert sorted(n.kw["executable"] for n in cameras) == ["camera_capture", "detector"]
    station = run(capture="false", detect="false", calib_dir=str(share / "calib"))
    assert {n.kw["executable"] for n in station} == {
        "associator",
        "tracker",
        "mavlink_uplink",
        "static_transform_publisher",
    }


def test_real_sources_use_the_package_calibration(launch_file):
    run, share = launch_file
    nodes = _by_executable(run(sources="/dev/video0,/dev/video2"))
    capture = nodes["camera_capture"][0].parameters
    assert capture["calib_dir"] == str(share / "calib")
    assert capture["sources"] == ["/dev/video0", "/dev/video2"]


def test_one_capture_process_per_camera(launch_file):
    run, share = launch_file
    nodes = run(
        capture_per_camera="true",
        calib_dir=str(share / "calib"),
        cameras="cam0,cam1",
        sources="/dev/video0,/dev/video2",
        detect="false",
        station="false",
        uplink="false",
        tf="false",
    )
    assert [n.kw["name"] for n in nodes] == ["camera_capture_cam0", "camera_capture_cam1"]
    assert [n.parameters["sources"] for n in nodes] == [["/dev/video0"], ["/dev/video2"]]
    assert [n.parameters["cameras"] for n in nodes] == [["cam0"], ["cam1"]]


def test_an_unknown_camera_stops_the_launch_naming_it(launch_file):
    run, share = launch_file
    with pytest.raises(RuntimeError, match="cam9 not in"):
        run(calib_dir=str(share / "calib"), cameras="cam0,cam9")
