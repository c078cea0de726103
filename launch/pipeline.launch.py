"""``ros2 launch uav_camera_array pipeline.launch.py``: the whole graph of CONTRACTS.md.

Starts ``camera_capture`` (one node for all cameras, or one per camera),
``detector``, ``associator``, ``tracker`` and ``mavlink_uplink`` with their
parameter files from ``config_dir`` (``pipeline.yaml`` for what they share,
then ``<node>.yaml``), and one ``static_transform_publisher`` per camera for
``map -> <camera>_optical`` from ``calib_dir/extrinsics.yaml``.

Arguments (``ros2 launch uav_camera_array pipeline.launch.py --show-args``):

* ``calib_dir``, ``config_dir``: default the package's ``share/`` folders (when the
  only capture sources are the default simulator scenario, the calibration of that
  scenario, ``share/.../bags/sample/calib``, so a bare launch needs no hardware);
* ``cameras``: comma-separated subset (default: every calibrated camera);
* ``use_sim_time``: for bag playback with ``--clock``;
* ``capture``, ``detect``, ``station``, ``uplink``, ``tf``: which parts run on this
  computer (``station`` = associator + tracker), for a split over several computers;
* ``capture_per_camera``: one capture process per camera; ``sources``: comma-separated
  capture sources overriding ``camera_capture.yaml`` (``sim``, ``/dev/video0``, ...).
"""

from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "uav_camera_array"

ARGUMENTS = {
    "calib_dir": (
        "",
        "calibration folder (default: share/calib; bags/sample/calib with the default simulator)",
    ),
    "config_dir": ("", "parameter files folder (default: the package's share/config)"),
    "cameras": ("", "comma-separated cameras to run (default: all in extrinsics.yaml)"),
    "use_sim_time": ("false", "use /clock (bag playback with --clock)"),
    "capture": ("true", "start camera_capture"),
    "capture_per_camera": ("false", "one camera_capture process per camera instead of one for all"),
    "sources": (
        "",
        "comma-separated capture sources, one per camera (default: camera_capture.yaml)",
    ),
    "detect": ("true", "start the detector"),
    "station": ("true", "start the associator and the tracker"),
    "uplink": ("true", "start mavlink_uplink"),
    "tf": ("true", "publish map -> <camera>_optical from extrinsics.yaml"),
    "log_level": ("info", "log level of the nodes"),
}


def _flag(context, name: str) -> bool:
    return LaunchConfiguration(name).perform(context).strip().lower() in ("1", "true", "yes", "on")


def _text(context, name: str) -> str:
    return LaunchConfiguration(name).perform(context).strip()


def _list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def _node_section(path: str, node: str) -> dict:
    """The ``ros__parameters`` of ``node`` in a parameter file ({} if absent)."""
    if not os.path.isfile(path):
        return {}
    with open(path) as handle:
        doc = yaml.safe_load(handle) or {}
    for key in (node, "/" + node):
        if isinstance(doc.get(key), dict):
            return dict(doc[key].get("ros__parameters") or {})
    return {}


def _camera_names(calib_dir: str) -> list[str]:
    path = os.path.join(calib_dir, "extrinsics.yaml")
    with open(path) as handle:
        doc = yaml.safe_load(handle) or {}
    return list((doc.get("cameras") or {}).keys())


def _static_transforms(calib_dir: str, cameras: list[str], use_sim_time: bool) -> list[Node]:
    with open(os.path.join(calib_dir, "extrinsics.yaml")) as handle:
        doc = yaml.safe_load(handle) or {}
    frame_id = str(doc.get("frame_id", "map"))
    out = []
    for cam in cameras:
        entry = doc["cameras"][cam]
        x, y, z = (str(float(v)) for v in entry["position"])
        qx, qy, qz, qw = (str(float(v)) for v in entry["orientation"])
        out.append(
            Node(
                package="tf2_ros",
                executable="static_transform_publisher",
                name=f"tf_{cam}_optical",
                arguments=[
                    "--x",
                    x,
                    "--y",
                    y,
                    "--z",
                    z,
                    "--qx",
                    qx,
                    "--qy",
                    qy,
                    "--qz",
                    qz,
                    "--qw",
                    qw,
                    "--frame-id",
                    frame_id,
                    "--child-frame-id",
                    f"{cam}_optical",
                ],  # fmt: skip
                parameters=[{"use_sim_time": use_sim_time}],
            )
        )
    return out


def _default_calib(context, share: str, config_dir: str) -> str:
    """The package's calib/, or, when this launch captures only from the default
    simulator scenario (the bundled demo), the calibration of that scenario, so that
    a bare ``ros2 launch`` runs the whole graph without hardware."""
    sample = os.path.join(share, "bags", "sample", "calib")
    if _flag(context, "capture") and os.path.isfile(os.path.join(sample, "extrinsics.yaml")):
        sources = _list(_text(context, "sources"))
        if not sources:
            section = _node_section(
                os.path.join(config_dir, "camera_capture.yaml"), "camera_capture"
            )
            sources = list(section.get("sources") or ["sim"])
        if all(src.strip() == "sim" for src in sources):
            return sample
    return os.path.join(share, "calib")


def _launch(context, *args, **kwargs) -> list:
    share = get_package_share_directory(PACKAGE)
    config_dir = _text(context, "config_dir") or os.path.join(share, "config")
    calib_dir = _text(context, "calib_dir") or _default_calib(context, share, config_dir)
    use_sim_time = _flag(context, "use_sim_time")
    log_level = _text(context, "log_level") or "info"
    cameras = _list(_text(context, "cameras"))
    all_cameras = _camera_names(calib_dir)
    unknown = [c for c in cameras if c not in all_cameras]
    if unknown:
        raise RuntimeError(f"cameras: {', '.join(unknown)} not in {calib_dir}/extrinsics.yaml")
    shared = {"calib_dir": calib_dir, "use_sim_time": use_sim_time}
    if cameras:
        shared["cameras"] = cameras
    pipeline_yaml = os.path.join(config_dir, "pipeline.yaml")

    def files(node: str) -> list:
        paths = [pipeline_yaml, os.path.join(config_dir, f"{node}.yaml")]
        return [p for p in paths if os.path.isfile(p)]

    def node(
        executable: str, name: str | None = None, params: list | None = None, **overrides
    ) -> Node:
        # Later entries win: the shared file, the node's file, then the launch arguments.
        return Node(
            package=PACKAGE,
            executable=executable,
            name=name or executable,
            output="screen",
            emulate_tty=True,
            parameters=(params if params is not None else files(executable))
            + [{**shared, **overrides}],
            ros_arguments=["--log-level", log_level],
        )

    actions: list = []
    sources = _list(_text(context, "sources"))
    if _flag(context, "capture"):
        if _flag(context, "capture_per_camera"):
            section = _node_section(
                os.path.join(config_dir, "camera_capture.yaml"), "camera_capture"
            )
            run = cameras or list(section.get("cameras") or []) or all_cameras
            per_camera = sources or list(section.get("sources") or [])
            for i, cam in enumerate(run):
                own = dict(section)
                own["cameras"] = [cam]
                if per_camera:
                    own["sources"] = [
                        per_camera[i] if len(per_camera) == len(run) else per_camera[0]
                    ]
                params = [p for p in [pipeline_yaml] if os.path.isfile(p)] + [own]
                actions.append(
                    node("camera_capture", f"camera_capture_{cam}", params, cameras=[cam])
                )
        else:
            extra = [{"sources": sources}] if sources else []
            actions.append(node("camera_capture", params=files("camera_capture") + extra))
    if _flag(context, "detect"):
        actions.append(node("detector"))
    if _flag(context, "station"):
        actions.append(node("associator"))
        actions.append(node("tracker"))
    if _flag(context, "uplink"):
        actions.append(node("mavlink_uplink"))
    if _flag(context, "tf"):
        actions.extend(_static_transforms(calib_dir, cameras or all_cameras, use_sim_time))
    return actions


def generate_launch_description() -> LaunchDescription:
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=_launch)])
