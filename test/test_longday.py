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
