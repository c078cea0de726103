"""rosbag2 reading and writing with ``rosbags`` (no ROS installation needed).

:class:`BagReader` streams a bag (MCAP or sqlite3, also ROS 1 ``.bag``) in log-time
order without loading it whole; a message that does not deserialise is skipped
and counted in :attr:`BagReader.stats` so one bad record does not lose a flight.
:class:`BagWriter` writes what ``ros2 bag info`` / ``ros2 bag play`` of Jazzy read
(metadata version 9, MCAP by default) and always finalises the bag, also when the
writing code raises, so whatever was written stays readable.
"""

from __future__ import annotations

import math
import sqlite3
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from .errors import UserError
from .messages import seconds_to_ns, stamp_from_msg


class BagError(UserError, OSError):
    """A bag cannot be read or written; the message names the bag path (and topic)."""


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag.

    ``stamp``: the header stamp in seconds when the type starts with a
    ``std_msgs/Header`` (the exposure time of an image), else the log time;
    ``log_time``: the recording time in integer nanoseconds; ``msg``: the
    deserialised message, or the raw CDR bytes when read with ``raw=True``.
    """

    topic: str
    msgtype: str
    stamp: float
    log_time: int
    msg: Any


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag: its message type and message count."""

    msgtype: str
    count: int


@dataclass
class BagStats:
    """What a read delivered and what it had to skip."""

    messages: int = 0
    skipped: int = 0
    skipped_by_topic: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def skip(self, topic: str, reason: str) -> None:
        self.skipped += 1
        self.skipped_by_topic[topic] = self.skipped_by_topic.get(topic, 0) + 1
        if len(self.warnings) < 10:
            self.warnings.append(f"{topic}: {reason}")


def jazzy_typestore() -> Any:
    """The rosbags typestore with the ROS 2 Jazzy message definitions."""
    from .messages import rosbags_types

    return rosbags_types().typestore


# Errors the storage layers raise on a damaged file (truncated MCAP, bad sqlite
# page, bad chunk compression): turned into one BagError naming the bag.
_STORAGE_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    EOFError,
    ValueError,
    KeyError,
    IndexError,
    OverflowError,  # a corrupt MCAP record length seeks past ssize_t
    struct.error,
    sqlite3.DatabaseError,
    AssertionError,
)
try:  # rosbags reads sqlite3 bags through apsw, whose errors are its own classes
    import apsw

    _STORAGE_ERRORS += (apsw.Error,)
except ImportError:  # pragma: no cover - a rosbags without apsw uses sqlite3
    pass


_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


class BagReader:
    """``with BagReader(path, topics) as bag: for m in bag.messages(): ...``.

    ``path``: a rosbag2 directory (or a ROS 1 ``.bag`` file); ``topics``: the topics
    to read (``None``: all); requested topics absent from the bag are listed in
    :attr:`missing_topics` rather than raising, so a caller can warn. Messages
    are deserialised with the type definitions the bag carries, falling back to
    ROS 2 Jazzy's.

    Raises:
        BagError: the path is missing, not a bag, or the bag is damaged (also
            when damage is found part-way through :meth:`messages`).
    """

    def __init__(self, path: str | Path, topics: Iterable[str] | None = None) -> None:
        self.path = Path(path)
        self.requested = None if topics is None else list(dict.fromkeys(topics))
        self.stats = BagStats()
        self.missing_topics: list[str] = []
        self._reader: Any = None
        self._connections: list[Any] = []
        self._header_first: dict[str, bool] = {}

    # ------------------------------------------------------------------ open/close

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        """Open the bag and read its index (not its messages). Raises :class:`BagError`."""
        from rosbags.highlevel import AnyReader, AnyReaderError

        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            raise BagError(f"{self.path}: not a rosbag2 directory (no metadata.yaml)")
        try:
            reader = AnyReader([self.path], default_typestore=jazzy_typestore())
            reader.open()
        except (AnyReaderError, *_STORAGE_ERRORS) as exc:
            raise BagError(f"{self.path}: cannot open bag: {_reason(exc)}") from exc
        self._reader = reader
        conns = list(reader.connections)
        if self.requested is not None:
            have = {c.topic for c in conns}
            self.missing_topics = [t for t in self.requested if t not in have]
            wanted = set(self.requested)
            conns = [c for c in conns if c.topic in wanted]
        self._connections = conns

    def close(self) -> None:
        """Close the bag (idempotent)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:  # noqa: BLE001 - closing a damaged file must not mask the real error
                pass

    def _require_open(self) -> Any:
        if self._reader is None:
            raise BagError(f"{self.path}: bag is not open (use it as a context manager)")
        return self._reader

    # ------------------------------------------------------------------ index

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Every topic of the bag (not only the requested ones) with type and count."""
        reader = self._require_open()
        out: dict[str, TopicInfo] = {}
        for conn in reader.connections:
            prev = out.get(conn.topic)
            count = int(conn.msgcount) + (prev.count if prev else 0)
            out[conn.topic] = TopicInfo(conn.msgtype, count)
        return dict(sorted(out.items()))

    @property
    def start_time(self) -> int:
        """Log time (ns) of the first message."""
        return int(self._require_open().start_time)

    @property
    def end_time(self) -> int:
        """Log time (ns) of the last message."""
        return int(self._require_open().end_time) - 1

    @property
    def duration(self) -> float:
        """Seconds between the first and the last message."""
        reader = self._require_open()
        if not reader.message_count:
            return 0.0
        # rosbags' end_time is one nanosecond after the last message
        return max(int(reader.end_time) - 1 - int(reader.start_time), 0) / 1_000_000_000

    @property
    def message_count(self) -> int:
        """Messages on the selected topics (from the bag's index, before any skipping)."""
        self._require_open()
        return sum(int(c.msgcount) for c in self._connections)

    # ------------------------------------------------------------------ messages

    def messages(
        self, raw: bool = False, start: float | None = None, stop: float | None = None
    ) -> Iterator[BagMessage]:
        """Stream the selected topics' messages in log-time order.

        ``raw=True`` yields the CDR bytes instead (decode them later, e.g. in a
        worker, with :meth:`deserialize`); ``stamp`` is still the header stamp,
        read from the fixed CDR position for header-first types. ``start``/``stop``
        bound the log time (s; an infinite bound is no bound). Messages that fail to
        deserialise are skipped and counted in :attr:`stats`. Raises
        :class:`BagError` if the file is damaged or a bound is NaN.
        """
        reader = self._require_open()
        start_ns, stop_ns = self._bound_ns(start, "start"), self._bound_ns(stop, "stop")
        if not self._connections:
            return
        stream = reader.messages(connections=self._connections, start=start_ns, stop=stop_ns)
        while True:
            try:
                item = next(stream)
            except StopIteration:
                return
            except _STORAGE_ERRORS as exc:
                raise BagError(
                    f"{self.path}: damaged after {self.stats.messages} messages: {_reason(exc)}"
                ) from exc
            except Exception as exc:  # rosbags' own ReaderError types on broken records
                if type(exc).__module__.startswith("rosbags"):
                    raise BagError(
                        f"{self.path}: damaged after {self.stats.messages} messages: {_reason(exc)}"
                    ) from exc
                raise
            conn, log_time, data = item
            topic, msgtype = conn.topic, conn.msgtype
            if raw:
                stamp = self._raw_stamp(msgtype, data)
                msg: Any = data
            else:
                try:
                    msg = reader.deserialize(data, msgtype)
                except Exception as exc:  # noqa: BLE001 - any deserialiser failure is one bad message
                    self.stats.skip(
                        topic,
                        f"message at {log_time * 1e-9:.9f} s does not deserialize: {_reason(exc)}",
                    )
                    continue
                header = getattr(msg, "header", None)
                stamp_msg = getattr(header, "stamp", None)
                stamp = stamp_from_msg(stamp_msg) if stamp_msg is not None else None
            if stamp is None:
                stamp = int(log_time) / 1_000_000_000
            self.stats.messages += 1
            yield BagMessage(topic, msgtype, stamp, int(log_time), msg)

    def _bound_ns(self, t: float | None, name: str) -> int | None:
        if t is None:
            return None
        if math.isnan(t):
            raise BagError(f"{self.path}: {name} time {t!r} is not a number")
        if math.isinf(t):
            return _INT64_MAX if t > 0 else _INT64_MIN
        # Clamped: sqlite3 compares in int64 and refuses larger integers.
        return min(max(seconds_to_ns(t), _INT64_MIN), _INT64_MAX)

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        """Deserialise raw CDR bytes of ``msgtype`` with this bag's type definitions.

        Raises :class:`BagError` naming the type if the bytes do not decode.
        """
        reader = self._require_open()
        try:
            return reader.deserialize(data, msgtype)
        except Exception as exc:  # noqa: BLE001
            raise BagError(
                f"{self.path}: {msgtype} message does not deserialize: {_reason(exc)}"
            ) from exc

    def _raw_stamp(self, msgtype: str, data: bytes | memoryview) -> float | None:
        first = self._header_first.get(msgtype)
        if first is None:
            try:
                _, fields = self._reader.typestore.fielddefs[msgtype]
                first = bool(fields) and fields[0][1] == (2, "std_msgs/msg/Header")
            except (KeyError, IndexError, TypeError):
                first = False
            self._header_first[msgtype] = first
        if not first or len(data) < 12:
            return None
        # CDR: 4-byte encapsulation header (byte 1: 0 = big, 1 = little endian), then
        # Header.stamp = (int32 sec, uint32 nanosec) at offset 4.
        order = "<" if bytes(data[1:2]) == b"\x01" else ">"
        sec, nsec = struct.unpack_from(order + "iI", data, 4)
        return (sec * 1_000_000_000 + nsec) / 1_000_000_000


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- writing

QOS_PROFILES = ("sensor_data", "reliable", "static")


def _qos(kind: str) -> Any:
    """The offered QoS a Jazzy publisher of this kind would record (rmw_qos_profile_*)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    # Durations 0/0 are RMW_DURATION_UNSPECIFIED, what rmw_qos_profile_* carry.
    zero = QosTime(0, 0)
    if kind == "sensor_data":  # rmw_qos_profile_sensor_data
        return Qos(QosHistory.KEEP_LAST, 5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
                   zero, zero, QosLiveliness.SYSTEM_DEFAULT, zero, False)  # fmt: skip
    if kind == "static":  # tf2_ros StaticTransformBroadcaster: latched
        return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                   zero, zero, QosLiveliness.SYSTEM_DEFAULT, zero, False)  # fmt: skip
    if kind == "reliable":  # rmw_qos_profile_default
        return Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                   zero, zero, QosLiveliness.SYSTEM_DEFAULT, zero, False)  # fmt: skip
    raise BagError(f"QoS profile {kind!r} is not one of {', '.join(QOS_PROFILES)}")


def default_qos(topic: str, msgtype: str) -> str:
    """CONTRACTS.md: camera streams best effort, ``/tf_static`` latched, everything else reliable.

    The topic rules are the live graph's (:func:`uav_camera_array.ros.qos.topic_qos`),
    so a bag written here records the QoS ``ros2 bag record`` would see, e.g.
    ``/<camera>/detections`` as sensor data; images and camera infos on any other
    topic are sensor data too.
    """
    from .ros.qos import topic_qos

    kind = topic_qos(topic)
    if kind == "latched":
        return "static"
    if kind == "sensor" or msgtype in (
        "sensor_msgs/msg/Image",
        "sensor_msgs/msg/CompressedImage",
        "sensor_msgs/msg/CameraInfo",
    ):
        return "sensor_data"
    return "reliable"


# Log times are stored as integer nanoseconds (uint64 in MCAP, int64 in sqlite3).
_MAX_LOG_TIME_S = 2**63 / 1e9


class BagWriter:
    """``with BagWriter(path) as bag: bag.add_topic(t, type); bag.write(t, msg, stamp)``.

    Writes a new rosbag2 directory in ``storage`` ``"mcap"`` (default, what Jazzy
    records) or ``"sqlite3"``, metadata version 9. Messages are rosbags message
    objects (serialised with the Jazzy definitions) or CDR bytes. Leaving the
    ``with`` block always finalises ``metadata.yaml`` and the storage index, so
    the messages written before an exception remain a readable bag.

    Raises:
        BagError: the path exists, the storage is unknown, a topic is written
            before it was added (for raw bytes) or added twice with another type.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", typestore: Any = None) -> None:
        self.path = Path(path)
        if storage not in ("mcap", "sqlite3"):
            raise BagError(f"{self.path}: storage {storage!r} is not one of mcap, sqlite3")
        self.storage = storage
        self.typestore = typestore if typestore is not None else jazzy_typestore()
        self.counts: dict[str, int] = {}
        self._writer: Any = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        """Create the bag directory and storage file. Raises :class:`BagError` if the path exists."""
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

        if self.path.exists():
            raise BagError(f"{self.path}: exists already; remove it or choose another output path")
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
            self._writer.open()
        except (WriterError, OSError) as exc:
            self._writer = None
            raise BagError(f"{self.path}: cannot create bag: {_reason(exc)}") from exc

    def add_topic(self, topic: str, msgtype: str, qos: str | Any | None = None) -> None:
        """Register ``topic`` with ``msgtype`` (``"sensor_msgs/msg/Image"``) and offered QoS.

        ``qos``: ``"sensor_data"``, ``"reliable"``, ``"static"``, a rosbags ``Qos``,
        or ``None`` for :func:`default_qos`. Adding a topic again with the same type
        is a no-op. Raises :class:`BagError` for an unknown type or a type clash.
        """
        writer = self._require_open()
        if topic in self._types:
            if self._types[topic] != msgtype:
                raise BagError(
                    f"{self.path}: topic {topic} already has type {self._types[topic]}, not {msgtype}"
                )
            return
        if msgtype not in self.typestore.types:
            raise BagError(f"{self.path}: topic {topic}: unknown message type {msgtype}")
        profile = qos if qos is not None else default_qos(topic, msgtype)
        profile = _qos(profile) if isinstance(profile, str) else profile
        self._connections[topic] = writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=[profile]
        )
        self._types[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, msg: Any, stamp: float) -> None:
        """Write ``msg`` on ``topic`` with log time ``stamp`` (s).

        A message object on a topic not yet added registers it with its own type
        and the default QoS. Raises :class:`BagError`, also for a ``stamp`` that is
        not a finite time in [0, 2**63 ns) (rosbag2 log times are unsigned 64-bit):
        refused before it reaches the storage, which cannot be finalised after one.
        """
        self._require_open()
        try:
            seconds = float(stamp)
        except (TypeError, ValueError):
            seconds = math.nan
        if not 0 <= seconds < _MAX_LOG_TIME_S:  # also false for NaN
            raise BagError(
                f"{self.path}: topic {topic}: log time {stamp!r} s is not a finite time >= 0"
            )
        msgtype = getattr(msg, "__msgtype__", None)
        if topic not in self._connections:
            if msgtype is None:
                raise BagError(f"{self.path}: topic {topic} was not added before writing raw bytes")
            self.add_topic(topic, msgtype)
        if msgtype is not None:
            if msgtype != self._types[topic]:
                raise BagError(
                    f"{self.path}: topic {topic} has type {self._types[topic]}, got a {msgtype}"
                )
            try:
                data = self.typestore.serialize_cdr(msg, msgtype)
            except Exception as exc:  # noqa: BLE001 - a field of the wrong type: name the topic
                raise BagError(
                    f"{self.path}: topic {topic}: cannot serialize {msgtype}: {_reason(exc)}"
                ) from exc
        else:
            try:
                memoryview(msg)  # CDR bytes: anything with the buffer protocol
            except TypeError:
                # Else the storage raises TypeError (MCAP) or stores str(msg) (sqlite3).
                raise BagError(
                    f"{self.path}: topic {topic}: expected a message or CDR bytes, "
                    f"got {type(msg).__name__}"
                ) from None
            data = msg
        self._writer.write(self._connections[topic], seconds_to_ns(stamp), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finalise the storage and ``metadata.yaml`` (idempotent). Raises :class:`BagError`."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.close()
        except Exception as exc:  # noqa: BLE001
            raise BagError(f"{self.path}: cannot finalise bag: {_reason(exc)}") from exc

    def _require_open(self) -> Any:
        if self._writer is None:
            raise BagError(
                f"{self.path}: bag is not open for writing (use it as a context manager)"
            )
        return self._writer


def bag_info(path: str | Path) -> dict[str, Any]:
    """Summary like ``ros2 bag info``: storage, duration (s), start (s), message count, topics.

    Raises :class:`BagError` for a missing or unreadable bag.
    """
    with BagReader(path) as bag:
        return {
            "path": str(bag.path),
            "duration": bag.duration,
            "start": bag.start_time * 1e-9,
            "messages": sum(t.count for t in bag.topics.values()),
            "topics": {
                name: {"type": t.msgtype, "count": t.count} for name, t in bag.topics.items()
            },
        }
