"""The ament_python layout that colcon build and ros2 run rely on."""

from __future__ import annotations

import configparser
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_package_xml_is_format_3_ament_python() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "dualstage_ros"
    assert root.find("export/build_type") is not None
    assert root.findtext("export/build_type") == "ament_python"
    deps = {e.text for e in root.iter() if e.tag.endswith("depend")}
    for needed in (
        "rclpy",
        "std_msgs",
        "sensor_msgs",
        "rosgraph_msgs",
        "diagnostic_msgs",
        "std_srvs",
        "lifecycle_msgs",
        "ament_index_python",
        "python3-numpy",
        "python3-yaml",
    ):
        assert needed in deps, f"package.xml lacks a dependency on {needed}"


def test_setup_cfg_installs_executables_into_lib_package() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/dualstage_ros"
    assert cfg["install"]["install_scripts"] == "$base/lib/dualstage_ros"


def test_resource_marker_and_configs() -> None:
    assert (ROOT / "resource" / "dualstage_ros").is_file()
    configs = sorted(p.name for p in (ROOT / "config").glob("*.yaml"))
    # the package configuration and the timer loop's (config.REALTIME_CONFIGS)
    assert configs == ["dualstage.yaml", "realtime_1khz.yaml", "realtime_500hz.yaml"]


def test_console_scripts_point_at_existing_mains() -> None:
    import importlib
    import re

    text = (ROOT / "setup.py").read_text()
    entries = re.findall(r'"(\w+) = ([\w.]+):(\w+)"', text)
    assert len(entries) >= 6
    for name, module, func in entries:
        mod = importlib.import_module(module)
        assert callable(getattr(mod, func)), f"{name}: {module}:{func} is not callable"
