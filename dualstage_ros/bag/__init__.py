"""MCAP rosbag2 bags: writer, reader, recover, info, play and report extraction (issue 4).

Pure Python over the ``mcap`` package; only :func:`record` (and the nodes) import rclpy.
See docs/bags.md for the formats and what survives which signal.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .format import qos_profile
from .reader import (
    BagContents,
    BagInfo,
    BagMessage,
    TopicInfo,
    bag_files,
    bag_info,
    iter_messages,
    read_bag,
    read_config_yaml,
)
from .recover import recover, recover_report
from .writer import CONFIG_METADATA_KEY, CONFIG_METADATA_NAME, BagWriter

if TYPE_CHECKING:
    from ..core.metrics import RunData

__all__ = [
    "CONFIG_METADATA_KEY",
    "CONFIG_METADATA_NAME",
    "BagContents",
    "BagInfo",
    "BagMessage",
    "BagWriter",
    "TopicInfo",
    "bag_files",
    "bag_info",
    "iter_messages",
    "load_applied",
    "load_run",
    "qos_profile",
    "read_bag",
    "read_config_yaml",
    "record",
    "recover",
    "recover_report",
]


def load_run(path: Any) -> RunData:
    """Contract topics of the bag at ``path`` -> RunData (see :mod:`.report`)."""
    from .report import load_run as _load_run

    return _load_run(path)


def load_applied(path: Any) -> Any:
    """The input applied in every period of the bag at ``path`` (see :mod:`.report`)."""
    from .report import load_applied as _load_applied

    return _load_applied(path)


def record(*args: Any, **kwargs: Any) -> Any:
    """Record topics to a bag in this process (rclpy); see :func:`.record.record`."""
    from .record import record as _record

    return _record(*args, **kwargs)
