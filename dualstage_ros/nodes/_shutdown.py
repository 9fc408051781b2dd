"""Signals of the node executables: SIGINT / SIGTERM request a shutdown, they never raise.

Python's default SIGINT handler raises ``KeyboardInterrupt`` at whatever bytecode the main thread
runs next -- inside a timer or service callback that the C++ ``EventsExecutor`` invoked, that
exception cannot unwind through C++ and the process aborts ("terminate called after throwing an
instance of 'pybind11::error_already_set'"). rclpy's own handlers (``SignalHandlerOptions.ALL``)
additionally shut the context down from a helper thread while a callback may still be
publishing ("publisher's context is invalid"). So the executables run rclpy with
``SignalHandlerOptions.NO`` and these handlers instead: a signal only records itself here; the
spin loop (:func:`dualstage_ros.nodes._common.run_nodes`) sees :func:`requested` between
callbacks, leaves the loop, destroys the nodes and shuts rclpy down in the main thread.

Every further SIGINT / SIGTERM while shutting down (the terminal's Ctrl-C to the process group
followed by the one ``ros2 launch`` forwards, then its SIGTERM) is counted and ignored, so the
clean-up -- the recorder finalizing its bag -- always completes; SIGKILL (the launch's last
step) is the only way to cut it short. When the clean-up is done (:func:`finish`) an executable
ignores both signals: the interpreter's own teardown (it resets Python-level handlers to the
default, which would let a late SIGINT kill the process with status -2) exits 0.

:func:`install_early` runs when the package ``dualstage_ros.nodes`` is imported by one of the
node executables (console script or ``python -m``), before rclpy and numpy are imported, so a
Ctrl-C during the start-up imports ends the process quietly too (only a signal within the
interpreter's own start-up, before this package is imported -- tens of ms -- still gets Python's
default). Imported as a library (tests, user code) nothing is installed until
:func:`run_nodes` runs in the main thread, and :func:`finish` restores the defaults then.
Stdlib only (it is imported before anything heavy).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from types import FrameType

__all__ = [
    "EXECUTABLES",
    "SIGNALS",
    "finish",
    "install",
    "install_early",
    "received",
    "requested",
    "reset",
]

#: the signals that request a shutdown
SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: node executables (console scripts and ``python -m dualstage_ros.nodes.<name>``)
EXECUTABLES = frozenset(
    {
        "trajectory_generator",
        "pcsmc_controller",
        "stage_simulator",
        "bag_recorder",
        "bag_player",
        "live_view",
        "excitation",
        "dualstage_composed",
        "composed",
    }
)

_received: list[int] = []  # every signal received, in order
_installed = False
_executable = False  # installed by install_early: this process is a node executable


def _on_signal(signum: int, _frame: FrameType | None) -> None:
    # runs in the main thread between two bytecodes, possibly inside a callback: record only
    _received.append(signum)


def install() -> bool:
    """Install the handlers of :data:`SIGNALS` (idempotent); only possible in the main thread.

    Returns True when they are installed.
    """
    global _installed
    if _installed:
        return True
    if threading.current_thread() is not threading.main_thread():
        return False
    for sig in SIGNALS:
        signal.signal(sig, _on_signal)
    _installed = True
    return True


def requested() -> bool:
    """True once SIGINT or SIGTERM has been received."""
    return bool(_received)


def received() -> tuple[int, ...]:
    """The signals received so far, in order (``signal.Signals`` values)."""
    return tuple(_received)


def reset() -> None:
    """Forget the received signals and restore the default handlers (in-process reuse, tests)."""
    global _installed
    _received.clear()
    if _installed and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        _installed = False


def executable_name(orig_argv: list[str] | None = None) -> str:
    """The program name this interpreter runs: the module of ``python -m <module>`` (last
    component) or the script's base name without ``.py``."""
    argv = list(sys.orig_argv if orig_argv is None else orig_argv)
    if "-m" in argv[1:]:
        i = argv.index("-m", 1)
        if i + 1 < len(argv):
            return argv[i + 1].rsplit(".", 1)[-1]
    # console script: [python, /path/bin/stage_simulator, ...]; direct exec: argv[0] is the script
    script = argv[1] if len(argv) > 1 and not argv[1].startswith("-") else argv[0]
    name = os.path.basename(script)
    return name[:-3] if name.endswith(".py") else name


def install_early() -> bool:
    """Install the handlers when this process is one of the node executables."""
    global _executable
    try:
        name = executable_name()
    except (AttributeError, IndexError, ValueError):
        return False
    _executable = name in EXECUTABLES and install()
    return _executable


def finish() -> None:
    """The clean-up is done: an executable ignores SIGINT / SIGTERM from now on (it is about to
    exit 0); a library caller gets the default handlers back."""
    if not _installed or threading.current_thread() is not threading.main_thread():
        return
    if _executable:
        for sig in SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
    else:
        reset()
