"""DDS settings the package relies on: a Fast DDS profile that carries large best-effort clouds.

Fast DDS's default shared-memory segment drops best-effort messages larger than ~512 KB between processes
on one machine, silently -- lidar clouds are larger.  ``config/fastdds.xml`` enlarges the segment; every
weedseg_ros executable points Fast DDS at it (before rclpy creates a participant) unless the user already
chose a profile file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

__all__ = ["PROFILE_VARIABLES", "config_file", "profiles_file", "use_package_dds_profile"]

PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
_NAME = "fastdds.xml"


def config_file(name: str) -> Path | None:
    """A file of the package's ``config/``: the source tree's, else the installed share directory's (colcon)."""
    source = Path(__file__).resolve().parents[1] / "config" / name
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return None
    try:
        installed = Path(get_package_share_directory("weedseg_ros")) / "config" / name
    except PackageNotFoundError:
        return None
    return installed if installed.is_file() else None


def profiles_file() -> Path | None:
    """The package's Fast DDS profile (:func:`config_file`)."""
    return config_file(_NAME)


def use_package_dds_profile(env: MutableMapping[str, str] | None = None) -> Path | None:
    """Point Fast DDS at the package profile in ``env`` (default ``os.environ``) unless one is set already.

    Returns the profile in effect (None if neither set nor found).  Call it before ``rclpy.init``.
    """
    env = os.environ if env is None else env
    for name in PROFILE_VARIABLES:
        if env.get(name):
            return Path(env[name])
    profile = profiles_file()
    if profile is not None:
        for name in PROFILE_VARIABLES:
            env[name] = str(profile)
    return profile
