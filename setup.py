"""ament_python build of dnav_ros (also a plain pip package for the PyPI-only ROS wheels)."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "dnav_ros"
HERE = Path(__file__).parent


def _requirements() -> list[str]:
    """requirements.txt is the single source of the pins."""
    lines = (HERE / "requirements.txt").read_text().splitlines()
    return [ln.split("#")[0].strip() for ln in lines if ln.split("#")[0].strip()]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["models/*.pt", "models/*.json", "models/*.onnx"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=_requirements(),
    python_requires=">=3.10",
    zip_safe=True,
    maintainer="dnav_ros maintainers",
    maintainer_email="dnav@example.com",
    description="D-Nav LiDAR navigation policy for UAVs, ROS 2 Jazzy.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dnav = dnav_ros.cli:main",
            "mavlink_bridge = dnav_ros.nodes.mavlink_bridge:main",
            "navigator = dnav_ros.nodes.navigator:main",
            "sim_bridge = dnav_ros.nodes.sim_bridge:main",
        ],
    },
)
