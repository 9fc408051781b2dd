"""ament_python build script for dualstage_ros (colcon build, pip install)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "dualstage_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/foxglove", glob("foxglove/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dualstage_ros developers",
    maintainer_email="dualstage-ros@example.com",
    description="Robust time-optimal coarse/fine dual-stage servo control (PCSMC) for ROS 2 Jazzy",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dualstage = dualstage_ros.cli:main",
            "trajectory_generator = dualstage_ros.nodes.trajectory_generator:main",
            "pcsmc_controller = dualstage_ros.nodes.pcsmc_controller:main",
            "stage_simulator = dualstage_ros.nodes.stage_simulator:main",
            "bag_recorder = dualstage_ros.nodes.bag_recorder:main",
            "bag_player = dualstage_ros.nodes.bag_player:main",
            "dualstage_composed = dualstage_ros.nodes.composed:main",
            "excitation = dualstage_ros.nodes.excitation:main",
            "live_view = dualstage_ros.nodes.live_view:main",
        ],
        "dualstage_ros.drivers": [
            "sim = dualstage_ros.drivers.sim:SimulatedStage",
        ],
    },
)
