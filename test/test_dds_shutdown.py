"""Ctrl-C as users do it: clean at every moment, with a finalized bag (issue 10).

A terminal's Ctrl-C sends SIGINT to the whole process group, and ``ros2 launch`` forwards one
more SIGINT to each node (then SIGTERM, then SIGKILL). Each trial starts the four executables
(the console scripts ``ros2 run`` starts: trajectory_generator, pcsmc_controller,
stage_simulator, bag_recorder) in one process group, sends SIGINT to the group at a varied moment
(during the start-up imports, while waiting for peers, during the move, at rest; SIGTERM in every
fifth trial, a plain ``kill``) and a second SIGINT to each process at a varied delay after it
(a SIGTERM to some, as launch escalates).
Every process must exit with status 0 within the time-out, print no traceback / abort / fatal
error, and -- when the recorder was recording when the first signal came -- leave a finalized
bag (metadata.yaml, MCAP summary read by the reader). Trials run in parallel batches, each on its
own ROS domain; lockstep and realtime alternate. The same through ``dualstage run``: SIGINT to
the launcher's group (the terminal's Ctrl-C) and again to each child.
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import ros_env

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "dualstage.yaml"
#: realtime trials run the shipped 1 kHz configuration (the package file is tuned for 5 kHz)
CONFIG_RT = ROOT / "config" / "realtime_1khz.yaml"
BIN = Path(sys.executable).parent
EXES = ("trajectory_generator", "pcsmc_controller", "stage_simulator", "bag_recorder")
DOMAINS = range(180, 190)  # one per parallel trial
BATCH = 5
EXIT_TIMEOUT_S = 45.0  # generous: other jobs (SCHED_FIFO ones too) share the 2 cores
#: what must never appear in a node's output on a clean stop
BAD = re.compile(
    r"Traceback|terminate called|Fatal Python error|\[FATAL\]|RCLError|Exception|"
    r"KeyboardInterrupt|Aborted|Segmentation"
)

pytestmark = pytest.mark.timeout(400)


@dataclass
class Trial:
    index: int
    mode: str
    first_s: float  # first SIGINT to the group: s after the recorder is ready (< 0: -s after the
    # package's handlers are installed in every process, i.e. during the start-up imports)
    second_s: dict[str, float]  # delay of the second signal to each process after the first
    second_sig: dict[str, int]
    first_sig: int
    tmp: Path
    domain: int
    codes: dict[str, int | None] = field(default_factory=dict)
    exit_s: dict[str, float] = field(default_factory=dict)  # exit after the first signal [s]
    logs: dict[str, str] = field(default_factory=dict)
    recording: bool = False  # the recorder was ready when the first SIGINT came
    error: str = ""


def _argv(name: str, mode: str, tmp: Path) -> list[str]:
    cfg = CONFIG_RT if mode == "realtime" else CONFIG
    p = ["--ros-args", "--params-file", str(cfg), "-p", f"mode:={mode}"]
    p += ["-p", "wait_for_recorder:=true"]
    if name == "stage_simulator":
        p += ["-p", "duration_s:=30.0", "-p", "exit_when_done:=true"]
    elif name == "pcsmc_controller":
        p += ["-p", f"loop_mode:={mode}", "-p", "mode:=dual"]
    elif name == "bag_recorder":
        p += ["-p", f"output:={tmp / 'bag'}", "-p", f"ready_file:={tmp / 'ready'}"]
        if mode == "lockstep":
            p += ["-p", "use_sim_time:=true"]
    return [str(BIN / name), *p]


def _handles_sigterm(pid: int) -> bool:
    """SIGTERM caught (``SigCgt``): the package's handlers are installed (Python's defaults leave
    SIGTERM alone), i.e. the interpreter's own start-up is over."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    m = re.search(r"^SigCgt:\s*([0-9a-f]+)", text, re.M)
    return m is not None and bool(int(m.group(1), 16) & (1 << (signal.SIGTERM - 1)))


def _kill_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _run_trial(t: Trial) -> None:
    env = ros_env(t.domain, PYTHONUNBUFFERED="1")
    procs: dict[str, subprocess.Popen[bytes]] = {}
    pgid = 0
    try:
        for name in EXES:
            log = open(t.tmp / f"{name}.log", "wb")  # noqa: SIM115 - closed right after Popen
            kw: dict[str, object] = {"process_group": 0} if not procs else {"process_group": pgid}
            p = subprocess.Popen(
                _argv(name, t.mode, t.tmp),
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                **kw,  # type: ignore[arg-type]
            )
            log.close()
            if not procs:
                pgid = p.pid
            procs[name] = p
        start = time.monotonic()
        if t.first_s >= 0.0:
            ready = t.tmp / "ready"
            while not ready.exists():
                if time.monotonic() - start > 90.0 or any(
                    p.poll() is not None for p in procs.values()
                ):
                    t.error = "recorder never ready"
                    return
                time.sleep(0.01)
            time.sleep(t.first_s)
        else:  # once every process runs the package's code (its handlers are installed)
            while not all(_handles_sigterm(p.pid) for p in procs.values()):
                if time.monotonic() - start > 60.0:
                    t.error = "handlers never installed"
                    return
                time.sleep(0.002)
            time.sleep(-t.first_s)
        t.recording = (t.tmp / "ready").exists()
        first = time.monotonic()
        _kill_group(pgid, t.first_sig)
        for name, delay in sorted(t.second_s.items(), key=lambda kv: kv[1]):
            time.sleep(max(0.0, first + delay - time.monotonic()))
            if procs[name].poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    procs[name].send_signal(t.second_sig[name])
        pending = dict(procs)
        while pending and time.monotonic() - first < EXIT_TIMEOUT_S:
            for name, p in list(pending.items()):
                if p.poll() is not None:
                    t.codes[name] = p.returncode
                    t.exit_s[name] = time.monotonic() - first
                    del pending[name]
            time.sleep(0.01)
        for name in pending:
            t.codes[name] = None
    finally:
        if pgid:
            _kill_group(pgid, signal.SIGKILL)
        for p in procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5.0)
        for name in procs:
            t.logs[name] = (t.tmp / f"{name}.log").read_text(errors="replace")


def _problems(t: Trial) -> list[str]:
    from dualstage_ros.bag import bag_info

    out: list[str] = [t.error] if t.error else []
    for name in EXES:
        code, log = t.codes.get(name), t.logs.get(name, "")
        if code != 0:
            out.append(f"{name} exit {code}")
        m = BAD.search(log)
        if m:
            out.append(f"{name} printed {m.group(0)!r}:\n{log[-1500:]}")
    if t.recording:
        bag = t.tmp / "bag"
        if not (bag / "metadata.yaml").exists():
            out.append("bag not finalized (no metadata.yaml)")
        else:
            try:
                bag_info(bag)
            except Exception as exc:  # the reader names what is wrong
                out.append(f"bag unreadable: {exc}")
    return out


def _trials(tmp: Path, n: int, seed: int) -> list[Trial]:
    rng = random.Random(seed)
    # the first SIGINT: during the imports (< 0: s after the start), then s after the recorder
    # is ready (waiting for peers, the move, at rest); spread over the trials
    firsts = [-0.01, -0.3, 0.0, 0.05, 0.2, 0.5, 0.8, 1.2, 1.6, 2.5]
    trials = []
    for i in range(n):
        sub = tmp / f"t{i}"
        sub.mkdir()
        seconds = {name: rng.choice([0.0, 0.005, 0.02, 0.06, 0.15, 0.4]) for name in EXES}
        sigs = {name: signal.SIGINT for name in EXES}
        if i % 4 == 3:  # launch's next step: SIGTERM after the SIGINT
            sigs[rng.choice(EXES)] = signal.SIGTERM
        trials.append(
            Trial(
                i,
                "lockstep" if i % 2 == 0 else "realtime",
                firsts[i % len(firsts)] + rng.uniform(0.0, 0.05),
                seconds,
                sigs,
                signal.SIGTERM if i % 5 == 4 else signal.SIGINT,  # a plain `kill` of the group
                sub,
                DOMAINS[i % BATCH],
            )
        )
    return trials


def test_double_sigint_at_any_moment_is_clean_and_finalizes_the_bag(tmp_path: Path) -> None:
    trials = _trials(tmp_path, 20, seed=10)
    for b in range(0, len(trials), BATCH):
        threads = [threading.Thread(target=_run_trial, args=(t,)) for t in trials[b : b + BATCH]]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    failures = {
        f"trial {t.index} ({t.mode}, first {t.first_s:+.2f} s, second {t.second_s})": p
        for t in trials
        if (p := _problems(t))
    }
    assert not failures, "\n".join(f"{k}: {v}" for k, v in failures.items())
    slowest = max((v, k, t.index) for t in trials for k, v in t.exit_s.items())
    print(f"slowest exit after the first signal: {slowest[0]:.2f} s ({slowest[1]}, #{slowest[2]})")
    # the trials did cover the cases: SIGINT while recording (bag finalized) and during start-up
    assert sum(t.recording for t in trials) >= 14
    assert any(not t.recording for t in trials)


# -- the same through `dualstage run` -------------------------------------------------------------


@dataclass
class RunTrial:
    index: int
    mode: str
    moment: str  # when the first SIGINT comes: "start" (the children were just started),
    # "ready" (the recorder), "moving" (the stage activated)
    after_s: float
    second_s: float  # the second SIGINT to the launcher and to each child, s after the first
    tmp: Path
    domain: int
    code: int | None = None
    stderr: str = ""
    left: list[str] = field(default_factory=list)
    logs: dict[str, str] = field(default_factory=dict)
    recording: bool = False
    error: str = ""


def _children(pid: int) -> list[object]:
    import psutil

    try:
        return list(psutil.Process(pid).children(recursive=True))
    except psutil.NoSuchProcess:
        return []


def _run_launcher_trial(t: RunTrial) -> None:
    import psutil

    out = t.tmp / "run"
    argv = [str(BIN / "dualstage"), "run", "--out", str(out), "--domain-id", str(t.domain)]
    argv += ["--duration", "600", "--timeout", "120", "--mode", t.mode, "--quiet"]
    if t.mode == "realtime":  # 500 Hz: the recommended layout there is four processes
        argv += ["--rate", "500"]
    proc = subprocess.Popen(
        argv,
        env=ros_env(t.domain),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        process_group=0,  # the terminal's foreground group: Ctrl-C goes to the group
        cwd=t.tmp,
    )
    kids: list[psutil.Process] = []
    try:
        start = time.monotonic()
        stage_log = out / "logs" / "stage_simulator.log"

        def reached() -> bool:
            if t.moment == "start":  # the children are starting (the launcher's SIGINT to them
                # waits until their handlers are installed: Supervisor, Child.starting)
                return len(_children(proc.pid)) >= 4
            if t.moment == "ready":
                return (out / "logs" / "bag_recorder.ready").exists()
            return stage_log.exists() and "activated" in stage_log.read_text(errors="replace")

        while not reached():
            if proc.poll() is not None or time.monotonic() - start > 60.0:
                t.error = f"never reached {t.moment!r}"
                return
            time.sleep(0.01)
        time.sleep(t.after_s)
        t.recording = (out / "logs" / "bag_recorder.ready").exists()
        kids = [p for p in _children(proc.pid) if isinstance(p, psutil.Process)]
        _kill_group(proc.pid, signal.SIGINT)
        time.sleep(t.second_s)
        # (the second SIGINT straight to a child that is still in its interpreter's own start-up
        # would meet Python's default handler: the documented residual window, not tested)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not all(
            _handles_sigterm(k.pid) or not k.is_running() for k in kids
        ):
            time.sleep(0.005)
        for p in [proc, *kids]:
            with contextlib.suppress(ProcessLookupError, psutil.NoSuchProcess):
                os.kill(p.pid, signal.SIGINT)
        try:
            _, t.stderr = proc.communicate(timeout=EXIT_TIMEOUT_S + 20.0)
        except subprocess.TimeoutExpired:
            t.error = "launcher did not exit"
        t.code = proc.returncode
        _, alive = psutil.wait_procs(kids, timeout=10.0)
        t.left = [" ".join(p.cmdline()[-3:]) for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for p in kids:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
        for log in (out / "logs").glob("*.log"):
            t.logs[log.stem] = log.read_text(errors="replace")


def test_ctrl_c_of_dualstage_run_twice_is_clean(tmp_path: Path) -> None:
    from dualstage_ros.bag import bag_info

    cases = [
        ("lockstep", "start", 0.0, 0.0),
        ("realtime", "start", 0.6, 0.1),
        ("lockstep", "ready", 0.0, 0.02),
        ("realtime", "ready", 0.3, 0.3),
        ("lockstep", "moving", 0.2, 0.005),
        ("realtime", "moving", 1.0, 0.15),
    ]
    trials = []
    for i, (mode, moment, after, second) in enumerate(cases):
        (tmp_path / f"r{i}").mkdir()
        trials.append(RunTrial(i, mode, moment, after, second, tmp_path / f"r{i}", 190 + i % 3))
    for b in range(0, len(trials), 3):
        threads = [
            threading.Thread(target=_run_launcher_trial, args=(t,)) for t in trials[b : b + 3]
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    failures: dict[str, list[str]] = {}
    for t in trials:
        p = [t.error] if t.error else []
        if t.code != 130:
            p.append(f"launcher exit {t.code}: {t.stderr[-1500:]}")
        if BAD.search(t.stderr):
            p.append(f"launcher printed: {t.stderr[-1500:]}")
        if t.left:
            p.append(f"left alive: {t.left}")
        for name, log in t.logs.items():
            if m := BAD.search(log):
                p.append(f"{name} printed {m.group(0)!r}:\n{log[-1500:]}")
        if t.recording:
            bag = t.tmp / "run" / "bag"
            if not (bag / "metadata.yaml").exists():
                p.append("bag not finalized (no metadata.yaml)")
            else:
                bag_info(bag)
        if p:
            failures[f"run trial {t.index} ({t.mode}, {t.moment} + {t.after_s} s)"] = p
    assert not failures, "\n".join(f"{k}: {v}" for k, v in failures.items())
    assert sum(t.recording for t in trials) >= 4
