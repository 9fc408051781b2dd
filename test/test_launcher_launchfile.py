"""launch/dualstage.launch.py: compiles, and names only executables and files the package installs.

``launch``/``launch_ros`` are not on PyPI, so the file is not executed here; it is parsed and its
``Node(package=..., executable=...)`` actions and config path are checked against setup.py and
the share directory.
"""

from __future__ import annotations

import ast
import py_compile
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "dualstage.launch.py"


def _console_block() -> str:
    """The ``console_scripts`` list of setup.py (not the other entry point groups)."""
    text = (ROOT / "setup.py").read_text()
    start = text.index('"console_scripts": [')
    return text[start : text.index("]", start)]


def _console_scripts() -> set[str]:
    return set(re.findall(r'"(\w+) = [\w.]+:\w+"', _console_block()))


def _node_calls(tree: ast.AST) -> list[dict[str, object]]:
    calls = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Node":
            kw: dict[str, object] = {}
            for k in node.keywords:
                if k.arg is not None:
                    kw[k.arg] = k.value.value if isinstance(k.value, ast.Constant) else k.value
            calls.append(kw)
    return calls


def test_launch_file_compiles(tmp_path: Path) -> None:
    py_compile.compile(str(LAUNCH), cfile=str(tmp_path / "x.pyc"), doraise=True)


def test_launch_file_starts_existing_executables_with_the_package_config() -> None:
    tree = ast.parse(LAUNCH.read_text())
    assert any(
        isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
        for n in tree.body
    )
    calls = _node_calls(tree)
    exes = {str(c["executable"]) for c in calls}
    assert {"trajectory_generator", "pcsmc_controller", "stage_simulator"} <= exes
    assert exes <= _console_scripts(), exes - _console_scripts()
    pkg_constant = next(
        n.value.value
        for n in tree.body
        if isinstance(n, ast.Assign)
        and getattr(n.targets[0], "id", None) == "PACKAGE"
        and isinstance(n.value, ast.Constant)
    )
    assert pkg_constant == "dualstage_ros"
    for c in calls:
        assert getattr(c["package"], "id", None) == "PACKAGE"
        if c["executable"] == "dualstage_composed":  # several nodes: each keeps its own name
            assert "name" not in c
            continue
        assert c["name"] == c["executable"]  # node names = YAML keys of the config
    # the config it loads exists in the source tree and is installed to share/<pkg>/config
    text = LAUNCH.read_text()
    # (lockstep: dualstage.yaml; mode:=realtime: realtime_1khz.yaml)
    assert 'os.path.join(get_package_share_directory(PACKAGE), "config")' in text
    for name in ("dualstage.yaml", "realtime_1khz.yaml"):
        assert f'os.path.join(share, "{name}")' in text
        assert (ROOT / "config" / name).is_file()
    assert (
        '("share/" + package_name + "/config", glob("config/*.yaml"))'
        in (ROOT / "setup.py").read_text()
    )
    # the stage (a lifecycle node) must bring itself up under ros2 launch
    assert '"autostart": True' in text


def test_launch_file_uses_only_launch_and_standard_imports() -> None:
    tree = ast.parse(LAUNCH.read_text())
    mods = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.module:
            mods.add(n.module.split(".")[0])
        elif isinstance(n, ast.Import):
            mods.update(a.name.split(".")[0] for a in n.names)
    assert mods <= {"os", "launch", "launch_ros", "ament_index_python"}, mods
