"""A driver from another package loads through ``driver`` without changing dualstage_ros."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from fixtures.faults import install_acme

PROBE = textwrap.dedent(
    """
    import json, sys
    from dualstage_ros.drivers.base import StageDriver, load_driver
    out = {}
    for spec in sys.argv[1:]:
        cls = load_driver(spec)
        d = cls()
        d.configure({"acme.position_only": True}, 1_000_000)
        d.write(1.0, -1.0)
        for _ in range(20):
            d.advance(1_000_000)
        s = d.read()
        d.stop()
        out[spec] = {
            "cls": cls.__module__ + "." + cls.__qualname__,
            "is_driver": issubclass(cls, StageDriver),
            "stamp_ns": s.stamp_ns, "y": list(s.positions), "v": s.velocities,
            "status": d.status(),
        }
        d.close()
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def acme_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return install_acme(tmp_path_factory.mktemp("acme"))


def _run(site: Path | None, *specs: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if site is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-c", PROBE, *specs],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_third_party_driver_loads_by_entry_point_and_module_class(acme_site: Path) -> None:
    res = _run(acme_site, "acme", "acme_stage_driver.driver:AcmeStage")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    for spec in ("acme", "acme_stage_driver.driver:AcmeStage"):
        r = out[spec]
        assert r["cls"] == "acme_stage_driver.driver.AcmeStage" and r["is_driver"]
        assert r["stamp_ns"] == 20_000_000
        assert r["v"] is None  # position_only honoured
        # u1 = +1 moves the coarse stage forward; u2 = -1 drives the fine stage into its stop
        assert 0.0 < r["y"][0] < 0.5 * 10.93 * 0.02**2
        assert r["y"][1] < 0.0
        assert r["status"]["driver"] == "acme" and r["status"]["stops"] == "1"


def test_driver_not_installed_is_refused_with_reason() -> None:
    res = _run(None, "acme")
    assert res.returncode != 0
    assert "driver = 'acme'" in res.stderr and "dualstage_ros.drivers" in res.stderr
    res = _run(None, "acme_stage_driver.driver:AcmeStage")
    assert res.returncode != 0 and "cannot load 'module:Class'" in res.stderr
