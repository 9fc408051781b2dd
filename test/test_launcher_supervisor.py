"""Process supervisor and ROS environment of ``dualstage run`` (no DDS: small dummy children)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from dualstage_ros import rosenv
from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.launcher import ChildFailedError, Supervisor, tail

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(60)


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(code)]


SLEEPER = _py(
    """
    import sys, time
    print("ready", flush=True)
    time.sleep(60)
    """
)
IGNORES_INT = _py(
    """
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(60)
    """
)
IGNORES_INT_TERM = _py(
    """
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    print("ready", flush=True)
    time.sleep(60)
    """
)


def _wait_for(path: Path, text: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.02)
    raise AssertionError(f"{text!r} never appeared in {path}: {tail(path)!r}")


def _gone(pid: int, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.02)
    return False


def test_stop_ladder_sigint_sigterm_sigkill(tmp_path: Path) -> None:
    with Supervisor(tmp_path, sigint_timeout_s=0.5, sigterm_timeout_s=0.5) as sup:
        a = sup.start("polite", SLEEPER)
        b = sup.start("deaf_to_int", IGNORES_INT)
        c = sup.start("stubborn", IGNORES_INT_TERM)
        for ch in (a, b, c):
            _wait_for(ch.log_path, "ready")
            assert ch.alive()
            # own session, so the launcher's Ctrl-C never reaches it directly
            assert os.getpgid(ch.pid) == ch.pid != os.getpgid(0)
        t0 = time.monotonic()
        codes = sup.stop_all()
        elapsed = time.monotonic() - t0
    assert codes["polite"] == -signal.SIGINT or codes["polite"] == 1  # KeyboardInterrupt
    assert codes["deaf_to_int"] == -signal.SIGTERM
    assert codes["stubborn"] == -signal.SIGKILL
    assert elapsed < 4.0  # the ladder steps are concurrent, not per child
    for ch in (a, b, c):
        assert not psutil.pid_exists(ch.pid) or _gone(ch.pid)


def test_child_that_dies_is_reported_with_name_and_log_tail(tmp_path: Path) -> None:
    crash = _py(
        """
        import sys
        for i in range(50):
            print(f"line {i}")
        print("fatal: controller exploded", file=sys.stderr)
        sys.exit(3)
        """
    )
    with Supervisor(tmp_path) as sup:
        sup.start("sleeper", SLEEPER)
        sup.start("pcsmc_controller", crash)
        deadline = time.monotonic() + 10
        with pytest.raises(ChildFailedError) as info:
            while time.monotonic() < deadline:
                sup.check()
                time.sleep(0.05)
        sleeper_pid = sup["sleeper"].pid
    err = info.value
    assert err.name == "pcsmc_controller" and err.returncode == 3
    assert "pcsmc_controller" in str(err) and "exited with code 3" in str(err)
    assert "fatal: controller exploded" in err.log_tail
    assert "line 0" not in err.log_tail  # only the tail
    assert _gone(sleeper_pid)


def test_expected_exit_zero_is_not_a_failure_but_nonzero_is(tmp_path: Path) -> None:
    with Supervisor(tmp_path) as sup:
        ok = sup.start("stage_simulator", _py("print('done')"))
        ok.expected_exit = True
        ok.wait(10)
        sup.check()  # exit 0 was planned
        bad = sup.start("other", _py("import sys; sys.exit(0)"))
        bad.wait(10)
        with pytest.raises(ChildFailedError, match="'other' exited with code 0"):
            sup.check()  # not planned: a node must not exit on its own


def test_killed_child_named_with_signal(tmp_path: Path) -> None:
    with Supervisor(tmp_path) as sup:
        ch = sup.start("bag_recorder", SLEEPER)
        _wait_for(ch.log_path, "ready")
        os.kill(ch.pid, signal.SIGKILL)
        ch.wait(5)
        with pytest.raises(ChildFailedError, match="'bag_recorder' was killed by SIGKILL"):
            sup.check()


LAUNCHER_SCRIPT = """
import sys, time
from pathlib import Path
from dualstage_ros.launcher import Supervisor, handle_termination_signals, Terminated
sleeper = [sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(60)"]
with handle_termination_signals():
    try:
        with Supervisor(Path(sys.argv[1]), sigint_timeout_s=1.0) as sup:
            for i in range(3):
                sup.start(f"child{i}", sleeper)
            print("pids", *[c.pid for c in sup], flush=True)
            while True:
                time.sleep(0.05)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
    except Terminated:
        print("terminated", flush=True)
        sys.exit(143)
"""


def _start_fake_launcher(tmp_path: Path) -> tuple[subprocess.Popen[str], list[int]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER_SCRIPT, str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("pids"), line
    pids = [int(p) for p in line.split()[1:]]
    for i in range(3):
        _wait_for(tmp_path / f"child{i}.log", "ready")
    return proc, pids


@pytest.mark.parametrize(
    ("sig", "code", "word"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_signal_to_launcher_stops_every_child(
    tmp_path: Path, sig: signal.Signals, code: int, word: str
) -> None:
    proc, pids = _start_fake_launcher(tmp_path)
    try:
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code and word in out
    for pid in pids:
        assert _gone(pid), f"child {pid} survived {sig.name} to the launcher"


def test_sigkill_of_launcher_still_takes_children_down(tmp_path: Path) -> None:
    """PR_SET_PDEATHSIG: even a launcher that cannot clean up leaves no child behind."""
    proc, pids = _start_fake_launcher(tmp_path)
    proc.kill()
    proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
    for pid in pids:
        assert _gone(pid), f"child {pid} survived SIGKILL of the launcher"


def test_tail_of_missing_and_long_files(tmp_path: Path) -> None:
    assert tail(tmp_path / "nope.log") == ""
    p = tmp_path / "x.log"
    p.write_text("".join(f"l{i}\n" for i in range(100)))
    assert tail(p, 3).splitlines() == ["l97", "l98", "l99"]


# -- rosenv -----------------------------------------------------------------------------------


def test_ros_environment_is_self_contained() -> None:
    base = {"PATH": "/usr/bin", "AMENT_PREFIX_PATH": "/opt/other", "ROS_LOCALHOST_ONLY": "1"}
    env = rosenv.ros_environment(57, base=base)
    prefixes = env["AMENT_PREFIX_PATH"].split(os.pathsep)
    assert prefixes[0] == sys.prefix and prefixes[-1] == "/opt/other"
    # the venv is an ament prefix of this package (scripts/setup made the marker)
    assert (Path(sys.prefix) / "share/ament_index/resource_index/packages/dualstage_ros").is_file()
    assert env["ROS_DOMAIN_ID"] == "57"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_LOCALHOST_ONLY" not in env
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert env["PYTHONUNBUFFERED"] == "1"
    assert env["PATH"] == "/usr/bin" and base["AMENT_PREFIX_PATH"] == "/opt/other"
    # children import the launcher's copy of the package
    root = env["PYTHONPATH"].split(os.pathsep)[0]
    assert (Path(root) / "dualstage_ros" / "rosenv.py").resolve() == Path(rosenv.__file__).resolve()


@pytest.mark.parametrize("bad", [-1, 233, 1000])
def test_bad_domain_id_refused(bad: int) -> None:
    with pytest.raises(ConfigurationError, match=rf"domain_id = {bad}: expected an integer in"):
        rosenv.ros_environment(bad, base={})


def test_domain_in_use_follows_fast_dds_port_mapping() -> None:
    assert rosenv.domain_in_use(0, {7400})
    assert rosenv.domain_in_use(0, {7649})
    assert not rosenv.domain_in_use(0, {7650})
    assert rosenv.domain_in_use(1, {7650})
    assert rosenv.domain_in_use(55, {7400 + 250 * 55 + 11})


def test_lease_skips_bound_and_locked_domains() -> None:
    # bind a UDP port of domain 58's block: the picker must skip it
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", 7400 + 250 * 58 + 3))
    except OSError:
        pytest.skip("port of domain 58 is taken")
    try:
        assert rosenv.domain_in_use(58)
        first = rosenv.lease_domain_id(candidates=[58, 59])
        assert first.domain_id == 59
        # 59 is now locked by us, 58 is bound: nothing left
        with pytest.raises(ConfigurationError, match="no free ROS domain id"):
            rosenv.lease_domain_id(candidates=[58, 59])
        first.release()
        again = rosenv.lease_domain_id(candidates=[58, 59])
        assert again.domain_id == 59
        again.release()
    finally:
        sock.close()


def test_lock_is_exclusive_across_processes() -> None:
    lease = rosenv.lease_domain_id(candidates=[56])
    try:
        code = (
            "from dualstage_ros import rosenv\n"
            "try:\n    rosenv.lease_domain_id(candidates=[56]); print('got')\n"
            "except ValueError: print('refused')\n"
        )
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, cwd=ROOT
        )
        assert out.stdout.strip() == "refused", out.stderr
    finally:
        lease.release()
