"""Process supervisor of ``dualstage run``: start, watch and stop children; leave none behind.

Every child runs in its own session (so its own process group: a Ctrl-C at the terminal reaches
only the launcher, which then stops the children in order) with ``PR_SET_PDEATHSIG = SIGTERM`` (a
child whose launcher dies, even by SIGKILL, is terminated by the kernel). stdout and stderr of a
child go to ``<log_dir>/<name>.log``.

Stopping a child (``stop``): SIGINT to its process group, wait ``sigint_timeout_s``; SIGTERM, wait
``sigterm_timeout_s``; SIGKILL, wait. ``stop_all`` does that for every child in reverse start order
(concurrently: the signals of one stage go to all children before waiting). ``close`` is
registered with ``atexit`` and is called on every exit path of the ``with`` block.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO

from .core.errors import DualStageError

__all__ = [
    "Child",
    "ChildFailedError",
    "Supervisor",
    "Terminated",
    "handle_termination_signals",
    "signals_deferred",
    "tail",
]

_PR_SET_PDEATHSIG = 1
#: a child stopped within this time of its start is first given up to this long to install its
#: signal handlers (see :meth:`Child.starting`) [s]
START_GRACE_S = 1.0


class ChildFailedError(DualStageError):
    """A child process died (or exited) when it should not have; message names it + log tail."""

    def __init__(self, name: str, returncode: int | None, log_tail: str) -> None:
        self.name = name
        self.returncode = returncode
        self.log_tail = log_tail
        how = describe_returncode(returncode)
        super().__init__(f"process '{name}' {how}; last lines of its log:\n{log_tail}")


class Terminated(BaseException):
    """Raised in the launcher by SIGTERM/SIGHUP (see :func:`handle_termination_signals`)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


def describe_returncode(returncode: int | None) -> str:
    """``"exited with code 3"``, ``"was killed by SIGKILL"`` or ``"is still running"``."""
    if returncode is None:
        return "is still running"
    if returncode < 0:
        try:
            return f"was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    return f"exited with code {returncode}"


def tail(path: Path, lines: int = 20, max_bytes: int = 16384) -> str:
    """The last ``lines`` lines of a text file ('' if it does not exist)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - max_bytes))
            data = fh.read()
    except OSError:
        return ""
    text = data.decode("utf-8", errors="replace")
    return "\n".join(text.splitlines()[-lines:])


def _child_preexec() -> None:  # pragma: no cover - runs in the forked child
    """In the child before exec: terminate it when the launcher (its parent) dies."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


@dataclass
class Child:
    """One supervised process."""

    name: str
    argv: list[str]
    popen: subprocess.Popen[bytes]
    log_path: Path
    started_at: float
    _log: IO[bytes] | None = field(default=None, repr=False)
    expected_exit: bool = False  # set when an exit is part of the plan (stage done, stopping)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        return tail(self.log_path, lines)

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (its own session); ignore if gone."""
        if self.popen.poll() is not None:
            # The leader is gone; its group may still hold stragglers (none of ours fork).
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)
            return
        try:
            os.killpg(self.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(sig)

    def starting(self) -> bool:
        """Alive, started less than :data:`START_GRACE_S` ago and not yet catching SIGTERM
        (Linux ``/proc``: the package's node executables install their shutdown handlers as the
        first thing they import; before that a SIGINT meets Python's default handler and its
        traceback). False where it cannot be told."""
        if not self.alive() or time.monotonic() - self.started_at > START_GRACE_S:
            return False
        try:
            text = Path(f"/proc/{self.pid}/status").read_text()
        except OSError:
            return False
        for line in text.splitlines():
            if line.startswith("SigCgt:"):
                return not int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1))
        return False

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.popen.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            return None


class Supervisor:
    """Start, watch and stop named child processes; nothing survives :meth:`close`.

    Use as a context manager. ``env`` is the base environment of every child (e.g.
    :func:`dualstage_ros.rosenv.ros_environment`).
    """

    def __init__(
        self,
        log_dir: Path,
        env: Mapping[str, str] | None = None,
        sigint_timeout_s: float = 5.0,
        sigterm_timeout_s: float = 3.0,
    ) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.sigint_timeout_s = sigint_timeout_s
        self.sigterm_timeout_s = sigterm_timeout_s
        self.children: dict[str, Child] = {}
        self._closed = False
        atexit.register(self.close)

    # -- lifecycle of the supervisor -------------------------------------------------------
    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop every child (SIGINT, SIGTERM, SIGKILL ladder) and close the logs (idempotent)."""
        if self._closed:
            return
        try:
            self.stop_all()
        finally:
            for child in self.children.values():
                if child._log is not None:
                    child._log.close()
                    child._log = None
            self._closed = True
            with contextlib.suppress(Exception):
                atexit.unregister(self.close)

    # -- children ----------------------------------------------------------------------------
    def start(
        self,
        name: str,
        argv: Sequence[str],
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> Child:
        """Start ``argv`` as child ``name`` (own session, output to ``<log_dir>/<name>.log``)."""
        if self._closed:
            raise DualStageError(f"start({name!r}): the supervisor is closed")
        if name in self.children and self.children[name].alive():
            raise DualStageError(f"start({name!r}): a child of that name is running")
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "ab")  # noqa: SIM115 (kept open for the child's lifetime)
        child_env = dict(self.env)
        if env:
            child_env.update(env)
        try:
            popen = subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=child_env,
                cwd=None if cwd is None else str(cwd),
                start_new_session=True,
                preexec_fn=_child_preexec,
                close_fds=True,
            )
        except OSError as exc:
            log.close()
            raise DualStageError(f"process '{name}': cannot start {argv[0]!r}: {exc}") from exc
        child = Child(name, list(argv), popen, log_path, time.monotonic(), log)
        self.children[name] = child
        return child

    def __iter__(self) -> Iterator[Child]:
        return iter(self.children.values())

    def __getitem__(self, name: str) -> Child:
        return self.children[name]

    def exited(self) -> list[Child]:
        """Children that have exited (in start order)."""
        return [c for c in self.children.values() if not c.alive()]

    def check(self) -> None:
        """Raise :class:`ChildFailedError` for the first child that exited unexpectedly.

        A child that was expected to exit but returned non-zero is also a failure.
        """
        for child in self.children.values():
            rc = child.returncode
            if rc is None:
                continue
            if not child.expected_exit or rc != 0:
                raise ChildFailedError(child.name, rc, child.log_tail())

    def stop(self, name: str) -> int | None:
        """Stop one child (SIGINT, then SIGTERM, then SIGKILL); returns its exit code."""
        return self.stop_many([name]).get(name)

    def stop_all(self) -> dict[str, int | None]:
        """Stop every child, the last started first; returns name -> exit code."""
        return self._stop(list(reversed(self.children.values())))

    def stop_many(self, names: list[str]) -> dict[str, int | None]:
        """Stop the children ``names`` together (each ladder step signals all of them before
        waiting); returns name -> exit code."""
        return self._stop([self.children[n] for n in names])

    def _stop(self, children: list[Child]) -> dict[str, int | None]:
        for child in children:
            child.expected_exit = True
        ladder = (
            (signal.SIGINT, self.sigint_timeout_s),
            (signal.SIGTERM, self.sigterm_timeout_s),
            (signal.SIGKILL, 5.0),
        )
        # a child still in its interpreter's start-up gets its shutdown handlers first (bounded)
        deadline = time.monotonic() + START_GRACE_S
        while any(c.starting() for c in children) and time.monotonic() < deadline:
            time.sleep(0.005)
        for sig, timeout in ladder:
            running = [c for c in children if c.alive()]
            if not running:
                break
            for child in running:
                child.signal_group(sig)
            deadline = time.monotonic() + timeout
            for child in running:
                child.wait(deadline - time.monotonic())
        # stragglers in the groups (none expected): make sure they are gone as well
        for child in children:
            child.signal_group(signal.SIGKILL)
        return {c.name: c.returncode for c in children}


class _SignalGate:
    """State of :func:`handle_termination_signals`: the signal raised already, and whether the
    main thread is inside :func:`signals_deferred` (an rclpy executor's spin, which invokes
    Python callbacks from C++: an exception raised there aborts the process)."""

    raised: int | None = None
    pending: int | None = None
    depth = 0


def _exception_for(signum: int) -> BaseException:
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Within the block a termination signal is only recorded; it is raised when the block
    ends (wrap every rclpy ``spin_once`` of the launcher in it)."""
    _SignalGate.depth += 1
    try:
        yield
    finally:
        _SignalGate.depth -= 1
    if _SignalGate.depth == 0 and _SignalGate.pending is not None:
        signum, _SignalGate.pending = _SignalGate.pending, None
        raise _exception_for(signum)


@contextlib.contextmanager
def handle_termination_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated` and SIGINT raises
    ``KeyboardInterrupt`` -- once, and never inside :func:`signals_deferred` (there it is raised
    when that block ends). The supervisor's clean-up then runs (stage shut down through its
    lifecycle, children stopped, the recorder last) and every further signal (the second
    Ctrl-C, a ``kill`` after it) is ignored until the block ends, so the clean-up is never cut
    short. The previous handlers are restored afterwards."""

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if _SignalGate.raised is not None:
            return  # already stopping
        _SignalGate.raised = signum
        if _SignalGate.depth > 0:
            _SignalGate.pending = signum
            return
        raise _exception_for(signum)

    _SignalGate.raised = _SignalGate.pending = None
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        old[sig] = signal.signal(sig, on_signal)
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def python_module_argv(module: str, *args: str) -> list[str]:
    """``[sys.executable, "-m", module, *args]``: how the launcher starts a node."""
    return [sys.executable, "-m", module, *args]
