"""``uav-camera-array detect SOURCE -o DETECTIONS.csv --camera NAME``: a detector over recorded frames.

SOURCE is a video file (anything ``cv2.VideoCapture`` opens), a folder of images
(read in sorted name order) or a rosbag2 (a folder with ``metadata.yaml``, or its
``.mcap`` / ``.db3`` file). Detector settings come from the ``detector`` section of
the ROS parameter files (``--config``, default the package's ``config/``), so the
offline run and the live node detect alike. Frames that cannot be read or used
are skipped, counted and named in the summary, never silently dropped.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..capture import IMAGE_SUFFIXES, list_image_folder
from ..config import load_parameters, unflatten
from ..csvio import DetectionWriter
from ..detection import DetectionError, make_detector
from ..errors import UserError
from ..progress import Progress
from ..types import DetectionFrame

log = logging.getLogger(__name__)

NODE = "detector"


class DetectError(UserError):
    """The detect command cannot run on this input; the message names the source, topic or option."""


@dataclass
class Frame:
    """One frame of a source: its stamp (s), the image, or why it could not be read."""

    stamp: float
    image: np.ndarray | None
    where: str
    problem: str = ""


@dataclass
class Tally:
    """What a run did and skipped."""

    frames: int = 0
    detections: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    first_reason: dict[str, str] = field(default_factory=dict)

    def skip(self, kind: str, reason: str) -> None:
        self.skipped[kind] = self.skipped.get(kind, 0) + 1
        if kind not in self.first_reason:
            self.first_reason[kind] = reason
            log.warning("%s", reason)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "detect",
        help="run a detector over a video, an image folder or a bag topic",
        description="Detect UAVs in every frame of SOURCE (video file, image folder or rosbag2) "
        "and write one CSV row per detection (stamp,camera,u,v,area,intensity; raw pixels, "
        "the centre of the top-left pixel is (0, 0)). Frames without detections get one row "
        "with empty u,v.",
    )
    parser.add_argument(
        "source", type=Path, metavar="SOURCE", help="video file, image folder or rosbag2"
    )
    parser.add_argument(
        "-o", "--out", type=Path, required=True, metavar="DETECTIONS.csv", help="output CSV"
    )
    parser.add_argument(
        "--camera", required=True, metavar="NAME", help="camera name written to the CSV"
    )
    parser.add_argument(
        "--config",
        type=Path,
        action="append",
        metavar="FILE|DIR",
        help="ROS 2 parameter file(s) or folder with a 'detector' section (repeatable; "
        "default: the package's config/)",
    )
    parser.add_argument(
        "--method",
        choices=("spot", "vibe"),
        default=None,
        help="override detector.method of the config",
    )
    parser.add_argument(
        "--topic",
        default=None,
        metavar="TOPIC",
        help="bag image topic (default /<camera>/image_raw/compressed, else /<camera>/image_raw)",
    )
    parser.add_argument(
        "--fps",
        type=float,
        default=None,
        metavar="F",
        help="frame rate for stamps = index / F (image folders whose names are not all numeric stamps;"
        " videos default to their own timestamps)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the detector over the source; 0 on success (bad input raises a one-line UserError)."""
    camera = str(args.camera).strip()
    if not camera:
        raise DetectError("--camera: empty camera name")
    if args.fps is not None and not (args.fps > 0 and np.isfinite(args.fps)):
        raise DetectError(f"--fps: expected a positive frame rate, got {args.fps}")
    params = _detector_params(args.config, args.method)
    detector = make_detector(params, name=camera)
    source: Path = args.source
    frames, total, label = open_source(source, camera, args.topic, args.fps)
    tally = Tally()
    t0 = time.perf_counter()
    last_stamp: float | None = None
    with DetectionWriter(args.out) as writer, Progress("detect", total=total, unit="frames") as bar:
        for frame in frames:
            bar.update(1, sim_time=frame.stamp if np.isfinite(frame.stamp) else None)
            if frame.image is None:
                tally.skip("unreadable", f"{frame.where}: {frame.problem}")
                continue
            if last_stamp is not None and not frame.stamp > last_stamp:
                tally.skip(
                    "out of order",
                    f"{frame.where}: stamp {frame.stamp!r} does not follow {last_stamp!r}",
                )
                continue
            try:
                found = detector.detect(frame.image)
            except DetectionError as exc:
                tally.skip("unusable", f"{frame.where}: {exc}")
                continue
            last_stamp = frame.stamp
            writer.write(DetectionFrame(camera, frame.stamp, found))
            tally.frames += 1
            tally.detections += len(found)
    wall = time.perf_counter() - t0
    rate = tally.frames / wall if wall > 0 else 0.0
    per = tally.detections / tally.frames if tally.frames else 0.0
    line = (
        f"detect: {tally.frames} frames of {camera} from {label} in {wall:.1f} s ({rate:.1f} frames/s): "
        f"{tally.detections} detections ({per:.2f} per frame) -> {args.out}"
    )
    if tally.skipped:
        line += "; skipped " + ", ".join(f"{n} {kind}" for kind, n in tally.skipped.items())
    print(line, file=sys.stdout)
    for kind, reason in tally.first_reason.items():
        print(f"  first {kind} frame: {reason}", file=sys.stdout)
    if tally.frames == 0:
        raise DetectError(f"{source}: no usable frame (see the reasons above)")
    return 0


def _detector_params(config: list[Path] | None, method: str | None) -> dict:
    """The ``detector`` node's parameters from the config files, with the --method override."""
    if config:
        paths = list(config)
    else:
        from ..pipeline import default_config_paths

        paths = default_config_paths()
    if paths:
        # The node's settings as the node (and replay) builds them: a bad value or a
        # name the node does not declare is refused here, naming the file.
        from ..pipeline import node_settings

        node_settings(paths, nodes=[NODE])
    params = unflatten(load_parameters(paths, NODE)) if paths else {}
    # The node also has its own (ROS-side) settings in that section; the detector
    # takes only its own keys.
    keep = {k: v for k, v in params.items() if k in ("method", "spot", "vibe")}
    if method is not None:
        keep["method"] = method
    return keep


# --------------------------------------------------------------------------- sources


def open_source(
    source: Path, camera: str, topic: str | None, fps: float | None
) -> tuple[Iterator[Frame], int | None, str]:
    """Frames of a video file, image folder or rosbag2: (frames, count if known, description).

    Raises:
        DetectError: the source does not exist, is not a video/folder/bag, or the
            bag lacks the image topic.
    """
    if not source.exists():
        raise DetectError(f"{source}: no such video file, image folder or bag")
    if _is_bag(source):
        return _bag_frames(source, camera, topic)
    if source.is_dir():
        return _folder_frames(source, fps)
    return _video_frames(source, fps)


def _is_bag(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").exists()
    return path.suffix in (".mcap", ".db3")


def _folder_frames(folder: Path, fps: float | None) -> tuple[Iterator[Frame], int, str]:
    # The live image-folder source's rule: numeric names are the stamps, else
    # natural name order (2.png before 10.png) at --fps.
    files, times, timing = list_image_folder(folder, fps or 1.0)
    if not files:
        raise DetectError(
            f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) and no metadata.yaml (not a bag)"
        )
    if timing == "file names" and fps is not None:
        log.warning("%s: the file names are stamps; --fps %g is not used", folder, fps)
    elif timing != "file names" and fps is None:
        log.warning(
            "%s: no --fps given and the file names are not all stamps;"
            " stamps are frame indices (1 frame per second)",
            folder,
        )

    def frames() -> Iterator[Frame]:
        for stamp, path in zip(times.tolist(), files):
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            problem = (
                ""
                if img is not None
                else "cannot be decoded as an image (truncated or not an image?)"
            )
            yield Frame(stamp, img, str(path), problem)

    return frames(), len(files), f"{folder} ({len(files)} images)"


def _video_frames(path: Path, fps: float | None) -> tuple[Iterator[Frame], int | None, str]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise DetectError(
            f"{path}: cannot be opened as a video (and is not an image folder or bag)"
        )
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    native_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)

    def frames() -> Iterator[Frame]:
        i = 0
        last = -np.inf
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                if fps is not None:
                    stamp = i / fps
                else:
                    # The container's timestamps when they advance; else index / its frame rate.
                    stamp = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
                    if not (np.isfinite(stamp) and stamp > last):
                        stamp = i / native_fps if native_fps > 0 else float(i)
                        if not stamp > last:
                            stamp = last + 1e-3
                last = stamp
                if img is not None and img.ndim == 3 and img.shape[2] == 3:
                    # Video decoders deliver BGR; grey is what the detectors take.
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                yield Frame(stamp, img, f"{path} frame {i}")
                i += 1
            if count > 0 and i < count:
                log.warning(
                    "%s: the video ended after %d of its %d frames (truncated?)", path, i, count
                )
        finally:
            cap.release()

    return frames(), (count if count > 0 else None), f"{path} (video)"


def _bag_frames(path: Path, camera: str, topic: str | None) -> tuple[Iterator[Frame], int, str]:
    from ..bagio import BagReader
    from ..messages import image_from_msg

    reader = BagReader(path)
    reader.open()
    topics = reader.topics
    images = {
        t: info
        for t, info in topics.items()
        if info.msgtype in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
    }
    if topic is None:
        for candidate in (f"/{camera}/image_raw/compressed", f"/{camera}/image_raw"):
            if candidate in images:
                topic = candidate
                break
    if topic is None or topic not in images:
        reader.close()
        wanted = topic or f"/{camera}/image_raw[/compressed]"
        have = ", ".join(sorted(images)) or "none"
        raise DetectError(
            f"{path}: no image topic {wanted} (image topics in the bag: {have}); use --topic"
        )
    reader.close()
    count = images[topic].count

    def frames() -> Iterator[Frame]:
        with BagReader(path, [topic]) as bag:
            for m in bag.messages():
                where = f"{path} {topic} at {m.stamp:.6f}"
                try:
                    img = image_from_msg(m.msg)
                except UserError as exc:
                    yield Frame(m.stamp, None, where, str(exc))
                    continue
                yield Frame(m.stamp, img, where)
            if bag.stats.skipped:
                log.warning("%s: %d messages could not be deserialised", path, bag.stats.skipped)

    return frames(), count, f"{path} {topic}"
