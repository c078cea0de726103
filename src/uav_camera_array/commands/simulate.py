"""``uav-camera-array simulate SCENARIO.yaml -o BAG``: render a synthetic flight into a rosbag2.

Thin action over :func:`uav_camera_array.sim.record.simulate`: load the scenario,
render, print what was written. BAG/config/ gets the package's parameter files with
the detector method that suits the scene (a NIR scene's lamps are bright spots; a visible
sky's UAVs are dark silhouettes among moving clouds, which ViBe's background model
separates), so ``replay BAG --config BAG/config`` detects what was rendered.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

import yaml

from ..bagio import BagError
from ..calibration.io import Rig
from ..config import from_parameters
from ..pipeline import default_config_paths
from ..sim.calibration_inputs import CalibrationInputSettings, write_calibration_inputs
from ..sim.record import simulate
from ..sim.scenario import ScenarioError, load_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="render a synthetic multi-camera flight into a rosbag2, with ground truth",
        description="Render the cameras of a scenario (config/scenarios/*.yaml) through their "
        "lens models into a rosbag2: PNG CompressedImage on /<camera>/image_raw/compressed "
        "(or raw Image with --raw-images), CameraInfo, /ground_truth/tracks and /tf_static; "
        "plus BAG/calib/ (the true calibration), BAG/truth.csv, BAG/truth_pixels.csv and "
        "BAG/config/ (the package's parameter files with the detector suited to the scene, "
        "for replay --config or the launch file's config_dir).",
    )
    parser.add_argument(
        "scenario", type=Path, metavar="SCENARIO.yaml",
        help="scenario file, or the name of a shipped one (e.g. demo, runway_landing_2cam)",
    )  # fmt: skip
    parser.add_argument(
        "-o", "--out", type=Path, required=True, metavar="BAG", help="bag folder to create"
    )
    parser.add_argument(
        "--storage",
        choices=("mcap", "sqlite3"),
        default="mcap",
        help="rosbag2 storage (default mcap)",
    )
    parser.add_argument(
        "--raw-images", action="store_true", help="write sensor_msgs/Image on /<camera>/image_raw"
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="override the scenario duration"
    )
    parser.add_argument(
        "--seed", type=int, default=None, metavar="N", help="override the scenario seed"
    )
    parser.add_argument(
        "--png-level", type=int, default=3, choices=range(10), metavar="0-9",
        help="zlib level of the PNG images (default 3)",
    )  # fmt: skip
    parser.add_argument(
        "--force", action="store_true", help="replace BAG if it is an existing bag folder"
    )
    parser.add_argument(
        "--calibration-inputs",
        action="store_true",
        help="also write BAG/calibration_inputs/: chessboard views per camera, a surveyed "
        "control-point CSV, its pixels CSV and lamp images (through the true cameras, "
        "also written there as calib_true/), for trying every calibrate step",
    )
    parser.add_argument(
        "--survey-sigma", type=float, default=CalibrationInputSettings.survey_sigma, metavar="M",
        help="with --calibration-inputs: 1-sigma survey error of the control points per "
        "axis (default %(default)s m)",
    )  # fmt: skip
    parser.add_argument(
        "--pixel-sigma", type=float, default=CalibrationInputSettings.pixel_sigma, metavar="PX",
        help="with --calibration-inputs: 1-sigma error of the listed control-point pixels "
        "(default %(default)s px)",
    )  # fmt: skip
    parser.set_defaults(func=run)


def resolve_scenario(path: Path) -> Path:
    """``path`` itself if it exists, else the shipped ``config/scenarios/<path>[.yaml]``.

    Raises ScenarioError naming the shipped scenarios when neither exists.
    """
    if path.exists() or path.parent != Path("."):
        return path
    from ..pipeline import find_data

    folder = find_data("config", "scenarios")
    if folder is not None:
        for candidate in (folder / path.name, folder / f"{path.name}.yaml"):
            if candidate.is_file():
                return candidate
        shipped = ", ".join(sorted(p.stem for p in folder.glob("*.yaml")))
        raise ScenarioError(
            f"{path}: no such scenario file or shipped scenario (shipped: {shipped})"
        )
    return path


# Detector method per scene mode (sim.scenario.SceneSpec.mode): NIR lamps are bright
# compact spots; visible-light UAVs are dark silhouettes that a spot detector misses
# among the clouds' edges, and that ViBe's background model (polarity dark) isolates.
SCENE_DETECTOR = {"nir": "spot", "visible": "vibe"}
# The detector section's own `method:` line (four spaces: directly under ros__parameters).
_METHOD_LINE = re.compile(r'^(    method:[ \t]*)("[^"]*"|\'[^\']*\'|[A-Za-z_]+)', re.MULTILINE)


def write_replay_config(out: Path, mode: str) -> Path:
    """``out/config/``: the package's parameter files, ``detector.yaml``'s method set
    for the scene. Both ``replay --config`` and ``ros2 launch ... config_dir:=`` read it.

    Raises :class:`OSError` if the folder cannot be written.
    """
    folder = out / "config"
    folder.mkdir(parents=True, exist_ok=True)
    for source in default_config_paths():
        for path in sorted(Path(source).glob("*.yaml")):
            shutil.copyfile(path, folder / path.name)
    method = SCENE_DETECTOR.get(mode, "spot")
    target = folder / "detector.yaml"
    text = target.read_text() if target.exists() else ""
    # Edit the line in place to keep the file's comments; if its layout is not the
    # expected one, write the parsed document back instead.
    edited = _METHOD_LINE.sub(lambda m: f'{m.group(1)}"{method}"', text, count=1)
    try:
        doc = yaml.safe_load(edited) or {}
        ok = doc["detector"]["ros__parameters"]["method"] == method
    except (yaml.YAMLError, KeyError, TypeError):
        doc, ok = {}, False
    if not ok:
        doc = yaml.safe_load(text) if text else None
        doc = doc if isinstance(doc, dict) else {}
        section = doc.setdefault("detector", {}).setdefault("ros__parameters", {})
        section["method"] = method
        edited = yaml.safe_dump(doc, sort_keys=False)
    header = f"# uav-camera-array simulate: method set to {method!r} for this {mode} scene.\n"
    target.write_text(header + edited)
    return folder


def run(args: argparse.Namespace) -> int:
    """Simulate; returns 0.

    Raises:
        ScenarioError, BagError: a bad scenario or output (one-line UserErrors).
        ConfigError: a negative --survey-sigma / --pixel-sigma (before anything is written).
        CalibrationInputsError: a camera gets no chessboard view or too few control points.
    """
    if args.duration is not None and not args.duration > 0:
        raise ScenarioError(
            f"--duration: expected a positive number of seconds, got {args.duration}"
        )
    scenario = load_scenario(resolve_scenario(args.scenario))
    # checked before rendering the flight: a bad setting must not cost a whole bag
    settings = (
        from_parameters(
            CalibrationInputSettings,
            {"survey_sigma": args.survey_sigma, "pixel_sigma": args.pixel_sigma},
            "simulate --calibration-inputs",
        )
        if args.calibration_inputs
        else None
    )
    out: Path = args.out
    if out.exists() and not args.force:
        raise BagError(
            f"{out}: exists already; remove it, choose another output path, or --force "
            "to replace a bag folder"
        )
    if out.exists() and args.force:
        # only ever delete something that is recognisably a bag folder
        if not (out / "metadata.yaml").is_file():
            raise BagError(f"{out}: --force replaces only a bag folder (no metadata.yaml here)")
        shutil.rmtree(out)
    result = simulate(
        scenario,
        out,
        storage=args.storage,
        raw_images=args.raw_images,
        duration=args.duration,
        seed=args.seed,
        png_level=args.png_level,
    )
    config_dir = write_replay_config(out, scenario.scene.mode)
    inputs = None
    if settings is not None:
        seed = args.seed if args.seed is not None else scenario.seed
        true_rig = Rig([c.camera for c in scenario.cameras])
        inputs = write_calibration_inputs(out, true_rig, seed, settings)
    frames = sum(result.frames.values())
    print(
        f"simulated {scenario.name}: {result.duration:.1f} s, {len(result.frames)} cameras, "
        f"{frames} frames ({sum(result.dropped.values())} dropped), {result.truth_samples} truth samples "
        f"in {result.wall_time:.1f} s ({result.duration / max(result.wall_time, 1e-9):.2f}x real time)",
        file=sys.stdout,
    )
    print(
        f"bag: {out} ({result.bag_bytes / 1e6:.1f} MB); calibration: {out / 'calib'}; truth: {out / 'truth.csv'}"
    )
    print(
        f"replay it: uav-camera-array replay {out} --calib {out / 'calib'} "
        f"--config {config_dir} -o OUT"
    )
    if inputs is not None:
        print(f"calibration inputs: {inputs} (commands in {inputs / 'README.md'})")
    return 0
