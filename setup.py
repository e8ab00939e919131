"""ament_python setup for weedseg_ros (colcon build on a robot, pip install -e in the dev venv)."""

import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "weedseg_ros"
# One source of truth for the version: weedseg_ros/__init__.py (package.xml is checked against it in a test).
VERSION = re.search(r'__version__ = "([^"]+)"', (Path(__file__).parent / PACKAGE / "__init__.py").read_text()).group(1)

# Console scripts: `ros2 run weedseg_ros <name>` runs install/weedseg_ros/lib/weedseg_ros/<name>.
CONSOLE_SCRIPTS = [
    "weedseg_ros = weedseg_ros.tools.cli:main",
    "replay = weedseg_ros.tools.cli:replay_main",
    "record = weedseg_ros.tools.cli:record_main",
    "simulate = weedseg_ros.tools.simulate:main",
    "pose_corrector = weedseg_ros.nodes.pose_corrector:main",
    "scan_integrator = weedseg_ros.nodes.scan_integrator:main",
    "colouriser = weedseg_ros.nodes.colouriser:main",
    "feature_extractor = weedseg_ros.nodes.feature_extractor:main",
    "classifier = weedseg_ros.nodes.classifier:main",
    "plant_mapper = weedseg_ros.nodes.plant_mapper:main",
    "weedseg_all = weedseg_ros.nodes.all_in_one:main",
]

setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="weedseg_ros maintainers",
    maintainer_email="weedseg-maintainers@example.org",
    description="Crop / weed / soil segmentation from lidar + camera for ROS 2",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
