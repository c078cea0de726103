"""``uav-camera-array uplink TRACKS.csv --connection URL``: a recording streamed to a
real pymavlink receiver at its recorded rate (scaled by ``--speed``)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from uav_camera_array.cli import main
from uav_camera_array.mavlink.peer import AutopilotPeer

RATE = 50.0  # Hz of the recording
N = 25


@pytest.fixture
def tracks_csv(tmp_path):
    """Track 7 flies east at 2 m/s for N rows; track 9 appears in every other row."""
    path = tmp_path / "tracks.csv"
    lines = ["stamp,track_id,x,y,z,vx,vy,vz,sigma"]
    for i in range(N):
        t = 1000.0 + i / RATE
        lines.append(f"{t:.6f},7,{2.0 * i / RATE:.4f},5.0,12.0,2.0,0.0,0.0,0.05")
        if i % 2 == 0:
            lines.append(f"{t:.6f},9,-3.0,-3.0,8.0,0.0,0.0,0.0,0.2")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def fast_config(tmp_path):
    """Rate limit above the recording's rate so every row goes out."""
    path = tmp_path / "uplink.yaml"
    path.write_text(
        "mavlink_uplink:\n  ros__parameters:\n    max_rate: 500.0\n    timesync: {enabled: false}\n"
    )
    return path


def test_streams_the_busiest_track_at_the_recorded_rate(tracks_csv, fast_config, capsys):
    with AutopilotPeer() as peer:
        rc = main(
            ["uplink", str(tracks_csv), "--connection", f"udpout:127.0.0.1:{peer.port}"]
            + ["--config", str(fast_config), "--speed", "2"]
        )
        err = capsys.readouterr().err
        sent = int(re.search(r"(\d+) sent", err).group(1))
        superseded = int(re.search(r"(\d+) over max_rate", err).group(1))
        got = peer.wait_for("ODOMETRY", count=sent, timeout=2.0)
    assert rc == 0 and "sending track 7" in err
    # Every row went out, or (sender stalled > 9 ms) was superseded by the next one.
    assert len(got) == sent and sent + superseded == N and sent >= N // 2
    # Re-stamped on the recording's time line divided by --speed (to the microsecond):
    # row i at i * 10 ms; ENU (x east) -> NED (y east), z up 12 -> down -12.
    rows = (np.array([m.time_usec for m in got]) - got[0].time_usec) / (1e6 / RATE / 2)
    assert np.all(np.abs(rows - np.round(rows)) <= 1e-3)
    np.testing.assert_allclose([m.y for m in got], 2.0 * np.round(rows) / RATE, atol=1e-4)
    np.testing.assert_allclose([m.z for m in got], -12.0)
    # Velocities scaled by --speed so position and velocity stay consistent.
    np.testing.assert_allclose([m.vy for m in got], 4.0, rtol=1e-6)


def test_track_option_picks_another_track(tracks_csv, fast_config):
    with AutopilotPeer() as peer:
        rc = main(
            ["uplink", str(tracks_csv), "--connection", f"udpout:127.0.0.1:{peer.port}"]
            + ["--config", str(fast_config), "--speed", "4", "--track", "9"]
        )
        got = peer.wait_for("ODOMETRY", count=(N + 1) // 2, timeout=2.0)
    assert rc == 0 and len(got) >= (N + 1) // 4
    np.testing.assert_allclose(
        [(m.x, m.y, m.z) for m in got], [(-3.0, -3.0, -8.0)] * len(got), atol=1e-6
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.csv", "--connection", "udpout:127.0.0.1:9"], "missing.csv: cannot read"),
        (["{csv}", "--connection", "udpout:127.0.0.1"], "--connection: 'udpout:127.0.0.1'"),
        (["{csv}", "--connection", "bogus:xx"], "--connection: 'bogus:xx': unknown scheme"),
        (["{csv}", "--connection", "/dev/nonexistent-tty,57600"], "--connection: cannot open"),
        (["{csv}", "--connection", "udpout:127.0.0.1:9", "--speed", "0"], "--speed"),
        (["{csv}", "--connection", "udpout:127.0.0.1:9", "--wait", "-3"], "--wait"),
        (["{csv}", "--connection", "udpout:127.0.0.1:9", "--track", "3"], "track 3 has no rows"),
    ],
    ids=[
        "missing-file",
        "bad-connection",
        "bad-scheme",
        "absent-serial",
        "bad-speed",
        "negative-wait",
        "absent-track",
    ],
)
def test_bad_input_exits_2_with_one_line(tracks_csv, fast_config, capsys, args, message):
    args = [a.replace("{csv}", str(tracks_csv)) for a in args]
    assert main(["uplink", *args, "--config", str(fast_config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("uav-camera-array: ") and message in err[-1]


def test_shared_parameters_of_the_other_nodes_are_ignored(tracks_csv, tmp_path):
    """``/**`` in pipeline.yaml names calib_dir for the other nodes; the uplink runs on
    the package's whole config folder as the ROS node (which ignores them) does."""
    from uav_camera_array.pipeline import find_data

    folder = tmp_path / "config"
    folder.mkdir()
    for name in ("pipeline.yaml", "mavlink_uplink.yaml"):
        (folder / name).write_text((find_data("config") / name).read_text())
    (folder / "zz_fast.yaml").write_text(
        "mavlink_uplink:\n  ros__parameters:\n    max_rate: 500.0\n    timesync: {enabled: false}\n"
    )
    with AutopilotPeer() as peer:
        rc = main(
            ["uplink", str(tracks_csv), "--connection", f"udpout:127.0.0.1:{peer.port}"]
            + ["--config", str(folder), "--speed", "4"]
        )
        got = peer.wait_for("ODOMETRY", count=1, timeout=2.0)
    assert rc == 0 and got


def test_an_unknown_name_in_the_uplinks_own_section_is_still_an_error(tracks_csv, tmp_path, capsys):
    path = tmp_path / "uplink.yaml"
    path.write_text("mavlink_uplink:\n  ros__parameters:\n    calib_dir: x\n")
    args = ["uplink", str(tracks_csv), "--connection", "udpout:127.0.0.1:9", "--config", str(path)]
    assert main(args) == 2
    assert "unknown parameter calib_dir" in capsys.readouterr().err.strip().splitlines()[-1]


def test_a_refused_tcp_connection_fails_at_once_with_one_line(tracks_csv, fast_config, capsys):
    """The node retries a link that will not open; the bench command reports it and stops."""
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["uplink", str(tracks_csv), "--connection", f"tcp:127.0.0.1:{port}"]
    assert main([*args, "--config", str(fast_config)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # the refusal only: nothing said of sending first
    assert err[0].startswith(f"uav-camera-array: --connection: cannot open tcp:127.0.0.1:{port}")


def test_an_absent_track_is_refused_before_the_link_opens(tracks_csv, fast_config, capsys):
    """--track is checked against the file first: the reason is the track, whatever the link."""
    args = ["uplink", str(tracks_csv), "--connection", "/dev/nonexistent-tty", "--track", "3"]
    assert main([*args, "--config", str(fast_config)]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("track 3 has no rows")
