"""``dualstage report`` on the bag of a real ``dualstage run`` (3 node processes + recorder).

- the report of the bag prints exactly the metrics the live run printed;
- the run extracted from the bag equals the offline simulation of the stored configuration
  sample by sample (positions, reference, command and every controller internal): recording and
  extraction lose nothing;
- the same bag rewritten by an independent rosbag2 writer (``rosbags``, as ``ros2 bag record -s
  mcap`` lays it out) and as a single ``.mcap`` file gives the same report.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ros_env

from dualstage_ros.bag import load_run, read_config_yaml

pytestmark = pytest.mark.timeout(240)
DUALSTAGE = [sys.executable, "-m", "dualstage_ros.cli"]


def _dualstage(*args: str, domain: int, timeout: float) -> str:
    proc = subprocess.run(
        [*DUALSTAGE, *args],
        env=ros_env(domain),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def _rewrite_with_rosbags(src: Path, dst: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with (
        AnyReader([src], default_typestore=ts) as reader,
        Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conns = {
            c.id: writer.add_connection(c.topic, c.msgtype, typestore=ts)
            for c in reader.connections
        }
        for conn, t_ns, raw in reader.messages():
            writer.write(conns[conn.id], t_ns, raw)


def test_report_of_a_run_bag_equals_the_live_run(tmp_path: Path) -> None:
    out = tmp_path / "out"
    live = json.loads(
        _dualstage(
            "run",
            "--json",
            "--quiet",
            "--out",
            str(out),
            "--domain-id",
            "48",
            "--duration",
            "0.2",
            "--timeout",
            "180",
            domain=48,
            timeout=200,
        )
        .strip()
        .splitlines()[-1]
    )
    bag = out / "bag"
    report = json.loads(_dualstage("report", str(bag), "--json", domain=48, timeout=60))
    assert report == live

    # the bag holds the run configuration; simulating it offline gives the recorded run
    assert read_config_yaml(bag) is not None
    from dualstage_ros.config import load_sim_config
    from dualstage_ros.core.simulate import simulate

    cfg = load_sim_config(out / "config.yaml")
    sim = simulate(cfg)
    run = load_run(bag)
    assert len(run) == len(sim)
    assert np.array_equal(run.t, sim.t)
    for name in ("y1", "y2", "yr", "vr", "ar", "u"):
        assert np.max(np.abs(getattr(run, name) - getattr(sim, name))) <= 1e-9, name
    assert run.internal_labels == sim.internal_labels
    assert run.internals is not None and sim.internals is not None
    assert np.max(np.abs(run.internals - sim.internals)) <= 1e-9

    # an independent rosbag2 writer (rosbags) and a single .mcap file: same report
    other = tmp_path / "rosbags_bag"
    _rewrite_with_rosbags(bag, other)
    rep2 = json.loads(_dualstage("report", str(other), "--json", domain=48, timeout=60))
    single = next(other.glob("*.mcap"))
    rep3 = json.loads(_dualstage("report", str(single), "--json", domain=48, timeout=60))
    # (the rewritten bag lacks the stored configuration, so alpha etc. come from detection)
    for key in ("max_abs_error_m", "rms_error_m", "final_abs_error_m", "samples"):
        assert rep2[key] == pytest.approx(live[key], rel=1e-12), key
        assert rep3[key] == rep2[key], key
