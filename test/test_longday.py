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
    """weedseg_all and the five node processes, stopped 3 times each (SIGINT and SIGTERM) while a drive is
    replayed into them: exit 0, no traceback in their output, within 5 s."""
    figures = longday.check_shutdown(drive, rounds=3, out=tmp_path)
    print(figures)
    assert figures["stops"] == 18 and figures["failures"] == 0, figures
    assert figures["exit_s_max"] <= 5.0, figures


def test_scans_lost_after_clock_jumps_both_ways_over_dds(drive: longday.Drive, tmp_path: Path):
    """The drive, garbage of another clock (the drive stamped 1.7e9 s earlier), the drive (a jump ahead),
    the drive stamped 3e8 s later, the drive (a jump back): each valid pass loses at most 2 scans."""
    figures = longday.check_clock_jump(drive, out=tmp_path)
    print(figures)
    assert figures["classified_first"] >= 0.7 * figures["scans"], figures
    for key in ("integrated", "classified"):
        assert figures[f"{key}_lost_after_jump_ahead"] <= 2, figures
        assert figures[f"{key}_lost_after_jump_back"] <= 2, figures
    assert figures["clock_jump_events"]["scan_integrator"] >= 2, figures
