"""A long day in the field, shortened for CI: the checks of ``weedseg_ros.tools.longday`` (``make soak`` runs
them at full size) over DDS into the node processes fed a simulated drive."""

from __future__ import annotations

from pathlib import Path

import pytest

from weedseg_ros.tools import longday


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> longday.Drive:
    return longday.prepare_drive(tmp_path_factory.mktemp("longday"))


def test_sigint_and_sigterm_stop_every_executable_cleanly_under_traffic(drive: longday.Drive, tmp_path: Path):
    """weedseg_all and every node process, stopped 3 times each (SIGINT and SIGTERM) while a drive is replayed
    into them: exit 0, no traceback in their output, within 5 s."""
    from weedseg_ros.tools.graph import GRAPH_NODES

    figures = longday.check_shutdown(drive, rounds=3, out=tmp_path)
    print(figures)
    assert figures["stops"] == 3 * (len(GRAPH_NODES) + 1) and figures["failures"] == 0, figures
    assert figures["exit_s_max"] <= 5.0, figures


def test_fuzzed_messages_into_the_running_graph_are_each_dropped_with_a_reason(drive: longday.Drive):
    """400 malformed clouds, images, camera infos and odometry messages (sizes, types, NaN/inf, huge dimensions,
    bad stamps, wrong frames) over DDS into the running graph, between two passes of the drive."""
    figures = longday.check_fuzz(drive, count=400, rate=0.3)
    print(figures)
    assert not figures["exited"] and not any(figures["internal_errors"].values()), figures
    for name, books in figures["per_node"].items():
        assert books["received"] > 0 and books["processed"] == 0 and books["dropped"] == books["received"], (name, figures)
    assert all(lost <= 2 for lost in figures["lost_after_fuzz"].values()), figures


@pytest.fixture(scope="module")
def line_scan_drive(tmp_path_factory) -> longday.Drive:
    return longday.prepare_drive(tmp_path_factory.mktemp("longday_linescan"), sensor="linescan", imu=True,
                                 compression="jpeg")


def test_fuzzed_laser_scans_imu_and_compressed_images_are_each_dropped_with_a_reason(line_scan_drive: longday.Drive):
    """The inputs of the line-scan robot (LaserScan, Imu, CompressedImage, with camera info and odometry)
    fuzzed over DDS into the graph running the line-scan drive: as for the VLP-16 graph."""
    figures = longday.check_fuzz(line_scan_drive, count=300, rate=0.3)
    print(figures)
    assert not figures["exited"] and not any(figures["internal_errors"].values()), figures
    fuzzed = {"/scan", "/imu", "/camera/image_raw/compressed", "/camera/camera_info", "/odom"}
    received = {t for books in figures["per_node"].values() for t, n in books["received_by_input"].items() if n > 0}
    assert received == fuzzed, figures
    for name, books in figures["per_node"].items():
        assert books["processed"] == 0 and books["dropped"] == books["received"] > 0, (name, figures)
    assert figures["first_pass"]["integrated"] >= len(line_scan_drive.scan_stamps) - 2, figures
    assert all(lost <= 2 for lost in figures["lost_after_fuzz"].values()), figures


def test_an_overloaded_graph_keeps_running_counts_what_it_skips_and_recovers(drive: longday.Drive):
    """15 s of the drive looped at 3x into the five processes, then 1x: every process alive, memory within 20 %
    of its value after the first loop, every message between the nodes received or counted as skipped, and
    the time until the latency is back at the 1x baseline measured (``make soak`` holds it to 2 s)."""
    figures = longday.check_overload(drive, seconds=15.0, recovery_window_s=10.0)
    print(figures)
    assert not figures["exited"] and figures["loops"] >= 5, figures
    assert all(abs(g) <= 20.0 for g in figures["rss_growth_percent"].values()), figures
    assert all(abs(u) <= 2 for u in figures["uncounted_between_nodes"].values()), figures
    assert any("skipped_while_busy" in drops for drops in figures["drops_during_overload"].values()), figures
    assert figures["recovery_s"] is not None, figures
