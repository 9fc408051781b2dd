"""``record(...)``: run a :class:`~dualstage_ros.nodes.bag_recorder.BagRecorder` in this process.

Used by ``dualstage bag record`` and by library users; the ``bag_recorder`` executable is the same
node with its own ``main()``. It initializes rclpy in a context of its own (so it composes with
other rclpy code in the process), records until ``duration_s`` (wall) elapses, ``stop()`` returns
true, or SIGINT / SIGTERM, and always finalizes the bag.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["record"]


def record(
    output: str | Path,
    topics: Sequence[str] | None = None,
    *,
    all_topics: bool = False,
    duration_s: float = 0.0,
    compression: str = "none",
    chunk_size: int = 256 * 1024,
    chunk_interval_s: float = 0.5,
    max_bag_size: int = 0,
    max_bag_duration_s: float = 0.0,
    config_yaml_path: str | Path | None = None,
    use_sim_time: bool = False,
    ready_file: str | Path | None = None,
    discovery_period_s: float = 0.1,
    namespace: str = "",
    stop: Callable[[], bool] | None = None,
) -> Path:
    """Record ``topics`` (default: the topic contract; ``all_topics`` for all) to ``output``.

    Returns the bag directory. Parameters are those of the ``bag_recorder`` node.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from ..nodes.bag_recorder import BagRecorder, spin_recorder

    overrides = [
        Parameter("output", value=str(output)),
        Parameter("all", value=bool(all_topics)),
        Parameter("duration_s", value=float(duration_s)),
        Parameter("compression", value=compression),
        Parameter("chunk_size", value=int(chunk_size)),
        Parameter("chunk_interval_s", value=float(chunk_interval_s)),
        Parameter("max_bag_size", value=int(max_bag_size)),
        Parameter("max_bag_duration_s", value=float(max_bag_duration_s)),
        Parameter("config_yaml_path", value=str(config_yaml_path or "")),
        Parameter("ready_file", value=str(ready_file or "")),
        Parameter("use_sim_time", value=bool(use_sim_time)),
        Parameter("discovery_period_s", value=float(discovery_period_s)),
    ]
    if topics is not None:
        overrides.append(Parameter("topics", value=[str(t) for t in topics]))
    context = rclpy.Context()
    rclpy.init(context=context)
    node: BagRecorder | None = None
    path = Path(output)
    try:
        node = BagRecorder(context=context, namespace=namespace, parameter_overrides=overrides)
        executor: Any = EventsExecutor(context=context)
        executor.add_node(node)

        def ok() -> bool:
            return context.ok() and not (stop is not None and stop())

        spin_recorder(node, executor, ok)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            path = node.close()
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return path
