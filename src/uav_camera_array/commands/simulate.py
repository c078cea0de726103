"""``uav-camera-array simulate SCENARIO.yaml -o BAG``: render a synthetic flight into a rosbag2.

Thin action over :func:`uav_camera_array.sim.record.simulate`: load the scenario,
render, print what was written. BAG/config/ gets the package's parameter files plus
the detector that suits the scene (a NIR scene's lamps are bright spots; a visible
sky's UAVs are dark silhouettes among moving clouds, which ViBe's background model
separates), so ``replay BAG --config BAG/config`` detects what was rendered.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from ..bagio import BagError
from ..pipeline import default_config_paths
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
        "for replay --config).",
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
SCENE_CONFIG = "scenario_detector.yaml"  # sorts after detector.yaml: it wins


def write_replay_config(out: Path, mode: str) -> Path:
    """``out/config/``: the package's parameter files and the scene's detector method.

    Raises :class:`OSError` if the folder cannot be written.
    """
    folder = out / "config"
    folder.mkdir(parents=True, exist_ok=True)
    for source in default_config_paths():
        for path in sorted(Path(source).glob("*.yaml")):
            shutil.copyfile(path, folder / path.name)
    method = SCENE_DETECTOR.get(mode, "spot")
    (folder / SCENE_CONFIG).write_text(
        f"# Written by 'uav-camera-array simulate' for a {mode} scene.\n"
        f'detector:\n  ros__parameters:\n    method: "{method}"\n'
    )
    return folder


def run(args: argparse.Namespace) -> int:
    """Simulate; returns 0. Raises ScenarioError / BagError (one-line UserErrors)."""
    if args.duration is not None and not args.duration > 0:
        raise ScenarioError(
            f"--duration: expected a positive number of seconds, got {args.duration}"
        )
    scenario = load_scenario(resolve_scenario(args.scenario))
    out: Path = args.out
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
    return 0
