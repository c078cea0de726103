"""rosbag2 writing and streaming reading on real MCAP and sqlite3 bags."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from uav_camera_array import messages as M
from uav_camera_array.bagio import BagError, BagReader, BagWriter, bag_info
from uav_camera_array.types import DetectionFrame, Detections, TrackEstimate, TrackSet

T = M.rosbags_types()


def image(stamp: float, value: int = 7) -> object:
    return M.compressed_image_to_msg(np.full((16, 20), value, np.uint8), stamp, "cam0_optical", T)


def tracks(stamp: float) -> object:
    est = TrackEstimate(stamp, 1, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), np.eye(6))
    return M.tracks_to_msg(TrackSet(stamp, (est,)), T)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_written_messages_read_back_in_log_time_order(tmp_path, storage):
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic("/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
        # written out of order: the reader must still deliver by log time
        for stamp in (0.3, 0.1, 0.2):
            bag.write("/cam0/image_raw/compressed", image(stamp), stamp)
        bag.write("/uav/tracks", tracks(0.15), 0.15)
    with BagReader(path) as bag:
        got = [(m.topic, m.stamp, m.log_time) for m in bag.messages()]
        assert bag.stats.messages == 4 and bag.stats.skipped == 0
    assert got == [
        ("/cam0/image_raw/compressed", 0.1, 100_000_000),
        ("/uav/tracks", 0.15, 150_000_000),
        ("/cam0/image_raw/compressed", 0.2, 200_000_000),
        ("/cam0/image_raw/compressed", 0.3, 300_000_000),
    ]


def test_reader_lists_topics_types_counts_and_duration(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        for i in range(5):
            bag.write("/cam0/image_raw/compressed", image(1.0 + 0.5 * i), 1.0 + 0.5 * i)
        bag.write("/uav/tracks", tracks(2.0), 2.0)
    info = bag_info(path)
    assert info["topics"] == {
        "/cam0/image_raw/compressed": {"type": "sensor_msgs/msg/CompressedImage", "count": 5},
        "/uav/tracks": {"type": "sensor_msgs/msg/PointCloud2", "count": 1},
    }
    assert info["duration"] == pytest.approx(2.0, abs=1e-9) and info["start"] == pytest.approx(1.0)


def test_topic_selection_reads_only_those_and_reports_absent_ones(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
        bag.write("/uav/tracks", tracks(1.0), 1.0)
    with BagReader(path, topics=["/uav/tracks", "/cam9/detections"]) as bag:
        assert [m.topic for m in bag.messages()] == ["/uav/tracks"]
        assert bag.missing_topics == ["/cam9/detections"]
        assert bag.message_count == 1


def test_header_stamp_not_log_time_is_the_message_stamp(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.write(
            "/cam0/image_raw/compressed", image(10.004), 10.02
        )  # exposure earlier than receipt
    with BagReader(path) as bag:
        (m,) = bag.messages()
        (r,) = bag.messages(raw=True)
    assert m.stamp == pytest.approx(10.004, abs=1e-9) and m.log_time == 10_020_000_000
    assert r.stamp == m.stamp and isinstance(r.msg, bytes | memoryview)


def test_raw_messages_deserialize_later(tmp_path):
    path = tmp_path / "bag"
    frame = DetectionFrame("cam1", 3.0, Detections([[5.0, 6.0]], [2.0], [50.0]))
    with BagWriter(path) as bag:
        bag.write("/cam1/detections", M.detections_to_msg(frame, "cam1_optical", T), 3.0)
    with BagReader(path) as bag:
        (r,) = bag.messages(raw=True)
        msg = bag.deserialize(r.msg, r.msgtype)
    np.testing.assert_array_equal(M.detections_from_msg(msg, "cam1").uv, [[5.0, 6.0]])


def test_message_that_does_not_deserialize_is_skipped_and_counted(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.add_topic("/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
        bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
        bag.write("/cam0/image_raw/compressed", b"\x00\x01\x00\x00\xff\xff", 2.0)  # truncated CDR
        bag.write("/cam0/image_raw/compressed", image(3.0), 3.0)
    with BagReader(path) as bag:
        stamps = [m.stamp for m in bag.messages()]
        assert stamps == [1.0, 3.0]
        assert bag.stats.skipped == 1 and bag.stats.skipped_by_topic == {
            "/cam0/image_raw/compressed": 1
        }
        assert "does not deserialize" in bag.stats.warnings[0]


def test_bag_is_finalised_when_the_writing_code_raises(tmp_path):
    path = tmp_path / "bag"
    with pytest.raises(RuntimeError):
        with BagWriter(path) as bag:
            bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
            bag.write("/cam0/image_raw/compressed", image(1.1), 1.1)
            raise RuntimeError("renderer crashed")
    with BagReader(path) as bag:
        assert [m.stamp for m in bag.messages()] == [1.0, 1.1]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), 1e30])
def test_unwritable_log_time_is_refused_and_the_bag_keeps_what_was_written(tmp_path, storage, bad):
    # A negative stamp made the MCAP writer raise OverflowError and then fail to
    # finalise, losing the whole bag; NaN/inf raised ValueError/OverflowError.
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage) as bag:
        bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
        with pytest.raises(BagError, match=r"topic /cam0/image_raw/compressed: log time .* >= 0"):
            bag.write("/cam0/image_raw/compressed", image(2.0), bad)
        bag.write("/cam0/image_raw/compressed", image(3.0), 3.0)
    with BagReader(path) as bag:
        assert [m.stamp for m in bag.messages()] == [1.0, 3.0]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_infinite_read_bounds_are_no_bounds_and_a_nan_bound_is_named(tmp_path, storage):
    # stop=inf raised OverflowError and start=nan ValueError from seconds_to_ns; a
    # bound beyond int64 nanoseconds (1e12 s) raised OverflowError from sqlite3.
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage) as bag:
        for t in (1.0, 2.0, 3.0):
            bag.write("/cam0/image_raw/compressed", image(t), t)
    with BagReader(path) as bag:
        assert [m.stamp for m in bag.messages(start=-np.inf, stop=np.inf)] == [1.0, 2.0, 3.0]
        assert [m.stamp for m in bag.messages(start=2.0, stop=np.inf)] == [2.0, 3.0]
        assert list(bag.messages(start=np.inf)) == [] == list(bag.messages(start=1e12))
        assert [m.stamp for m in bag.messages(start=-1e12, stop=1e12)] == [1.0, 2.0, 3.0]
        with pytest.raises(BagError, match="stop time nan is not a number"):
            list(bag.messages(stop=np.nan))


def test_missing_bag_is_an_error_naming_the_path(tmp_path):
    with pytest.raises(BagError, match="nothing_here: no such bag"):
        BagReader(tmp_path / "nothing_here").open()


def test_directory_without_metadata_is_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="no metadata.yaml"):
        BagReader(tmp_path).open()


def test_damaged_storage_file_is_an_error_naming_the_bag(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        for i in range(20):
            bag.write("/cam0/image_raw/compressed", image(i * 0.1, i), i * 0.1)
    mcap = path / "bag.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[:40] + b"\x5a" * (len(data) - 40))  # keep the magic, destroy the records
    with pytest.raises(BagError, match=str(path)):
        with BagReader(path) as bag:
            list(bag.messages())


def test_mcap_record_with_a_corrupt_length_is_an_error_naming_the_bag(tmp_path):
    # A record length beyond ssize_t made rosbags' seek raise OverflowError, which
    # escaped messages() as is.
    import struct

    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        for i in range(3):
            bag.write("/cam0/image_raw/compressed", image(i + 1.0, i), i + 1.0)
    mcap = path / "bag.mcap"
    data = bytearray(mcap.read_bytes())
    chunk = data.index(b"\x06", 8)  # the first record after the header: an uncompressed chunk
    # chunk opcode+length (9), start/end time, uncompressed size (24), crc (4),
    # compression "" (4), records length (8): then the chunk's first record
    first = chunk + 9 + 24 + 4 + 4 + 8
    struct.pack_into("<Q", data, first + 1, 2**63 + 5)
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match=f"{path}: damaged after 0 messages"):
        with BagReader(path) as bag:
            list(bag.messages())


def test_sqlite3_page_damaged_after_opening_is_an_error_naming_the_bag(tmp_path):
    # rosbags reads sqlite3 through apsw; its CorruptError (a damaged data page
    # found part-way) escaped messages() as is. The offset is inside a page
    # holding message rows of this bag's layout.
    path = tmp_path / "bag"
    with BagWriter(path, storage="sqlite3") as bag:
        for i in range(30):
            bag.write("/a", M.rosbags_types().new("std_msgs/msg/String", data="x" * 100), 1.0 + i)
    db = path / "bag.db3"
    data = bytearray(db.read_bytes())
    data[28584:28592] = bytes(8)
    db.write_bytes(bytes(data))
    with pytest.raises(BagError, match=f"{path}: damaged after"):
        with BagReader(path) as bag:
            list(bag.messages())


def test_writer_refuses_to_overwrite(tmp_path):
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path).open()


def test_raw_bytes_need_an_added_topic(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(BagError, match="/x was not added"):
            bag.write("/x", b"\x00\x01\x00\x00", 1.0)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("bad", ["not cdr", 5, None, {"data": "x"}])
def test_an_object_that_is_neither_message_nor_bytes_is_refused(tmp_path, storage, bad):
    # MCAP raised TypeError; sqlite3 stored "not cdr" and 5 as records that then
    # failed to deserialise.
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage) as bag:
        bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
        with pytest.raises(BagError, match="topic /cam0/image_raw/compressed: expected a message"):
            bag.write("/cam0/image_raw/compressed", bad, 2.0)
    with BagReader(path) as bag:
        assert [m.stamp for m in bag.messages()] == [1.0] and bag.stats.skipped == 0


def test_metadata_has_what_ros2_bag_info_and_play_read(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.write("/cam0/image_raw/compressed", image(1.0), 1.0)
        bag.write("/uav/tracks", tracks(1.5), 1.5)
        bag.write("/tf_static", M.tf_message([], T), 1.0)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9  # what Jazzy's rosbag2 writes and reads
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["bag.mcap"] and (path / "bag.mcap").exists()
    assert meta["message_count"] == 3
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert meta["duration"]["nanoseconds"] == 500_000_000
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for t in topics.values():
        tm = t["topic_metadata"]
        assert tm["serialization_format"] == "cdr" and tm["type_description_hash"].startswith(
            "RIHS01_"
        )
        assert isinstance(tm["offered_qos_profiles"], list)  # v9: a list, not a YAML string
    qos = {name: t["topic_metadata"]["offered_qos_profiles"][0] for name, t in topics.items()}
    assert qos["/cam0/image_raw/compressed"]["reliability"] == "best_effort"  # sensor data
    assert qos["/uav/tracks"]["reliability"] == "reliable"
    assert qos["/tf_static"]["durability"] == "transient_local"  # latched for late joiners


def test_storage_files_carry_what_jazzys_storage_plugins_check(tmp_path):
    import sqlite3
    import struct

    mcap_bag, db_bag = tmp_path / "m", tmp_path / "s"
    for path, storage in ((mcap_bag, "mcap"), (db_bag, "sqlite3")):
        with BagWriter(path, storage=storage) as bag:
            bag.write("/uav/tracks", tracks(1.0), 1.0)
    data = (mcap_bag / "m.mcap").read_bytes()
    assert data[:8] == b"\x89MCAP0\r\n" and data[8] == 0x01  # magic, then the Header record
    (n,) = struct.unpack_from("<I", data, 17)
    assert data[21 : 21 + n] == b"ros2"  # rosbag2_storage_mcap only opens the ros2 profile
    with sqlite3.connect(db_bag / "s.db3") as db:
        (version,) = db.execute("SELECT schema_version FROM schema").fetchone()
        cols = {row[1] for row in db.execute("PRAGMA table_info(topics)")}
    assert version == 4  # the sqlite3 schema of Jazzy's rosbag2_storage_default_plugins
    assert {"offered_qos_profiles", "type_description_hash"} <= cols


def test_writer_names_unknown_types_type_clashes_and_bad_qos(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(BagError, match="/x: unknown message type foo_msgs/msg/Bar"):
            bag.add_topic("/x", "foo_msgs/msg/Bar")
        bag.add_topic("/uav/tracks", "sensor_msgs/msg/PointCloud2")
        bag.add_topic("/uav/tracks", "sensor_msgs/msg/PointCloud2")  # again: a no-op
        with pytest.raises(
            BagError, match="/uav/tracks already has type sensor_msgs/msg/PointCloud2"
        ):
            bag.add_topic("/uav/tracks", "nav_msgs/msg/Odometry")
        with pytest.raises(
            BagError, match="/uav/tracks has type sensor_msgs/msg/PointCloud2, got a"
        ):
            bag.write("/uav/tracks", image(1.0), 1.0)
        with pytest.raises(BagError, match="QoS profile 'fast'"):
            bag.add_topic("/y", "sensor_msgs/msg/Image", qos="fast")


def test_recorded_qos_is_the_live_graphs_for_every_contract_topic():
    """A bag records what a live publisher offers (ros/qos.py): detections are a camera
    stream (sensor data) like images and camera infos; /uav/* and diagnostics reliable."""
    from uav_camera_array.bagio import default_qos

    pc2 = "sensor_msgs/msg/PointCloud2"
    assert default_qos("/cam0/detections", pc2) == "sensor_data"
    assert default_qos("/cam0/camera_info", "sensor_msgs/msg/CameraInfo") == "sensor_data"
    assert default_qos("/cam0/image_raw", "sensor_msgs/msg/Image") == "sensor_data"
    assert default_qos("/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage") == (
        "sensor_data"
    )
    for topic in ("/uav/observations", "/uav/tracks", "/ground_truth/tracks"):
        assert default_qos(topic, pc2) == "reliable"
    assert default_qos("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray") == "reliable"
    assert default_qos("/tf_static", "tf2_msgs/msg/TFMessage") == "static"
