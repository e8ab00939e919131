"""The Fast DDS profile that lets large best-effort clouds cross process boundaries."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from weedseg_ros.dds import PROFILE_VARIABLES, profiles_file, use_package_dds_profile


def test_profile_is_valid_xml_with_a_large_shared_memory_segment():
    path = profiles_file()
    assert path is not None and path.is_file()
    root = ET.parse(path).getroot()
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    sizes = [int(e.text) for e in root.iterfind(".//p:transport_descriptor/p:segment_size", ns)]
    assert sizes and max(sizes) >= 16 * 1024 * 1024
    default = root.find(".//p:participant[@is_default_profile='true']", ns)
    assert default is not None


def test_profile_is_set_only_when_the_user_chose_none():
    env: dict[str, str] = {}
    chosen = use_package_dds_profile(env)
    assert chosen == profiles_file()
    assert all(env[name] == str(chosen) for name in PROFILE_VARIABLES)
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    assert str(use_package_dds_profile(mine)) == "/etc/my_profile.xml"
    assert mine == {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
