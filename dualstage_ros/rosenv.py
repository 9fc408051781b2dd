"""ROS 2 environment for the launcher and its child processes (nothing sourced or activated).

``dualstage`` must work when called by its path from a fresh shell: no ``source setup.bash``, no
activated venv. This module computes the environment the ROS processes need:

- ``AMENT_PREFIX_PATH`` containing the ament prefix this package is installed in: ``sys.prefix``
  (the venv: ``scripts/setup`` made ``share/ament_index/.../dualstage_ros`` and
  ``lib/dualstage_ros`` there; the PyPI ROS wheels index their packages there too) or the colcon
  install prefix (``<install>/dualstage_ros``, found from this module's location);
- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (discovery never leaves the machine);
- an isolated ``ROS_DOMAIN_ID``: the one given, else a free one picked per run (no UDP port of
  the domain bound on this host, and an exclusive lock file held for the run so that two
  launchers starting at the same moment never pick the same domain);
- ``RMW_IMPLEMENTATION=rmw_fastrtps_cpp``;
- ``PYTHONUNBUFFERED=1`` so children's logs are written as they happen;
- ``PYTHONPATH`` starting with the directory of the imported ``dualstage_ros`` package, so the
  children run the same copy as the launcher.

Fast DDS port mapping (RTPS spec defaults): domain ``d`` uses UDP ports
``7400 + 250 * d`` (multicast discovery) up to ``7400 + 250 * d + 249`` (unicast, 2 per
participant), so a domain is "in use" on this host when any port of that block is bound.
"""

from __future__ import annotations

import fcntl
import os
import random
import sys
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from .core.errors import ConfigurationError

__all__ = [
    "DOMAIN_ID_MAX",
    "DomainLease",
    "ament_prefixes",
    "apply_to_current_process",
    "check_domain_id",
    "domain_in_use",
    "lease_domain_id",
    "package_root",
    "ros_environment",
]

PACKAGE = "dualstage_ros"
DOMAIN_ID_MAX = 232  # highest id whose Fast DDS port block fits below 65536
PORT_BASE = 7400
PORT_DOMAIN_GAIN = 250
AUTO_DOMAIN_RANGE = (100, 230)  # picked from here when no id is given
LOCK_DIR = Path(tempfile.gettempdir()) / "dualstage_ros-domains"


def _is_ament_prefix(prefix: Path) -> bool:
    """True when ``prefix`` holds the ament index marker of this package."""
    return (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()


def ament_prefixes() -> list[str]:
    """Ament prefixes that hold ``dualstage_ros`` (and its ROS dependencies), best first.

    ``sys.prefix`` (the venv) when it is an ament prefix; the colcon install prefix when this
    module lives in ``<prefix>/lib/pythonX.Y/site-packages/dualstage_ros``; and, if neither is
    marked (e.g. a plain ``pip install``), ``sys.prefix`` anyway: the PyPI ROS wheels index the
    ROS packages there.
    """
    found: list[str] = []
    here = Path(__file__).resolve().parent  # .../site-packages/dualstage_ros or the source tree
    candidates = [Path(sys.prefix)]
    if len(here.parents) >= 4:
        candidates.append(here.parents[3])  # <prefix>/lib/pythonX.Y/site-packages/dualstage_ros
    for cand in candidates:
        if _is_ament_prefix(cand) and str(cand) not in found:
            found.append(str(cand))
    if str(Path(sys.prefix)) not in found:
        found.append(str(Path(sys.prefix)))
    return found


def _merge_paths(first: Iterable[str], existing: str | None) -> str:
    """``first`` then the entries of ``existing`` (os.pathsep separated), without duplicates."""
    out: list[str] = []
    for p in [*first, *((existing or "").split(os.pathsep))]:
        if p and p not in out:
            out.append(p)
    return os.pathsep.join(out)


def _bound_udp_ports() -> set[int]:
    """Local UDP ports bound on this host (from /proc/net/udp and udp6; empty if unreadable)."""
    ports: set[int] = set()
    for name in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(name, encoding="ascii") as fh:
                next(fh, None)
                for line in fh:
                    cols = line.split()
                    if len(cols) > 1 and ":" in cols[1]:
                        ports.add(int(cols[1].rsplit(":", 1)[1], 16))
        except OSError:
            continue
    return ports


def domain_in_use(domain_id: int, bound: set[int] | None = None) -> bool:
    """True when a UDP port of the Fast DDS port block of ``domain_id`` is bound on this host."""
    ports = _bound_udp_ports() if bound is None else bound
    lo = PORT_BASE + PORT_DOMAIN_GAIN * domain_id
    return any(lo <= p < lo + PORT_DOMAIN_GAIN for p in ports)


def check_domain_id(domain_id: int) -> int:
    """Validate a ROS domain id (integer in [0, DOMAIN_ID_MAX])."""
    if isinstance(domain_id, bool) or not isinstance(domain_id, int):
        raise ConfigurationError(f"domain_id = {domain_id!r}: expected an integer")
    if not 0 <= domain_id <= DOMAIN_ID_MAX:
        raise ConfigurationError(
            f"domain_id = {domain_id}: expected an integer in [0, {DOMAIN_ID_MAX}]"
        )
    return domain_id


@dataclass
class DomainLease:
    """A ROS domain id held for the duration of a run (release() or process exit frees it)."""

    domain_id: int
    _fh: IO[str] | None = field(default=None, repr=False)

    def release(self) -> None:
        """Drop the lock on the domain id (idempotent)."""
        if self._fh is not None:
            try:
                fcntl.flock(self._fh, fcntl.LOCK_UN)
            finally:
                self._fh.close()
                self._fh = None


def _try_lock(domain_id: int) -> IO[str] | None:
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fh = open(LOCK_DIR / f"{domain_id}.lock", "a+", encoding="ascii")  # noqa: SIM115
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        return None
    return fh


def lease_domain_id(
    domain_id: int | None = None, candidates: Iterable[int] | None = None
) -> DomainLease:
    """Lease ``domain_id`` (taken as given, locked when possible) or pick a free one.

    A picked id has no bound UDP port in its Fast DDS block and is not locked by another
    ``dualstage`` process. Raises :class:`ConfigurationError` when none is free.
    """
    if domain_id is not None:
        check_domain_id(domain_id)
        return DomainLease(domain_id, _try_lock(domain_id))
    pool = list(candidates) if candidates is not None else list(range(*AUTO_DOMAIN_RANGE))
    random.shuffle(pool)
    bound = _bound_udp_ports()
    for cand in pool:
        check_domain_id(cand)
        if domain_in_use(cand, bound):
            continue
        fh = _try_lock(cand)
        if fh is not None:
            return DomainLease(cand, fh)
    raise ConfigurationError(
        f"domain_id: no free ROS domain id among {len(pool)} candidates; pass --domain-id N"
    )


def ros_environment(
    domain_id: int, base: Mapping[str, str] | None = None, extra_prefixes: Iterable[str] = ()
) -> dict[str, str]:
    """The environment for a ROS process of this package on ``domain_id`` (a new dict).

    ``base`` defaults to ``os.environ``; its ``AMENT_PREFIX_PATH`` entries are kept after ours.
    """
    env = dict(os.environ if base is None else base)
    env["AMENT_PREFIX_PATH"] = _merge_paths(
        [*extra_prefixes, *ament_prefixes()], env.get("AMENT_PREFIX_PATH")
    )
    env["ROS_DOMAIN_ID"] = str(check_domain_id(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env["PYTHONUNBUFFERED"] = "1"
    # the children import the same copy of this package as the launcher (a colcon install run
    # by its path, without its setup script sourced, is not on the default sys.path)
    env["PYTHONPATH"] = _merge_paths([package_root()], env.get("PYTHONPATH"))
    return env


def package_root() -> str:
    """The directory that holds the imported ``dualstage_ros`` package (its sys.path entry)."""
    return str(Path(__file__).resolve().parents[1])


def apply_to_current_process(domain_id: int) -> dict[str, str]:
    """Set :func:`ros_environment` in ``os.environ`` (call before ``rclpy.init``); returns it."""
    env = ros_environment(domain_id)
    for key in ("AMENT_PREFIX_PATH", "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        os.environ[key] = env[key]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ["RMW_IMPLEMENTATION"] = env["RMW_IMPLEMENTATION"]
    os.environ["PYTHONUNBUFFERED"] = "1"
    return env
