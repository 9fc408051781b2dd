"""The ROS-style YAML (``config/dualstage.yaml``) <-> core config objects.

One file configures the nodes (``--ros-args --params-file``) and the offline simulator:

.. code-block:: yaml

    /**:                        # shared by every node
      ros__parameters:
        control_rate_hz: 2000.0
        nominal: {coarse: {a: 2.146, b: 10.93}, fine: {a: 2.695, b: 40.97}}
    trajectory_generator: {ros__parameters: {...}}   # flat_specs(TrajectoryConfig)
    pcsmc_controller:     {ros__parameters: {...}}   # flat_specs(ControllerConfig)
    stage_simulator:      {ros__parameters: {...}}   # flat_specs(PlantConfig)
    dualstage:            {ros__parameters: {...}}   # offline-only run options of SimConfig

Nested mappings are flattened with ``.`` exactly as rcl does (``observer: {enabled: true}`` is
the parameter ``observer.enabled``). A node key may carry a namespace (``/axis_x/pcsmc_controller``
matches ``pcsmc_controller``). A key under a node that is neither a core parameter of that node nor
one of its :data:`NODE_ONLY_PARAMETERS` raises :class:`ConfigurationError` naming the key; node-only
parameters are ignored by the offline simulator. Under ``stage_simulator`` with a ``driver`` other
than ``sim`` the driver's own parameters are accepted unchecked; ``bag_recorder`` and
``bag_player`` sections are accepted unchecked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from .core.errors import ConfigurationError
from .core.spec import flat_specs, from_flat, to_flat

__all__ = [
    "NODE_FIELDS",
    "NODE_ONLY_PARAMETERS",
    "OFFLINE_KEY",
    "SHARED_PARAMETERS",
    "config_node_only",
    "default_config_path",
    "dump_yaml",
    "load_sim_config",
    "load_yaml_sections",
    "sim_config_from_dict",
]

#: top-level key of the offline-only run options (a node name no node uses)
OFFLINE_KEY = "dualstage"
#: offline-only options of SimConfig (under the ``dualstage`` key)
OFFLINE_PARAMETERS: tuple[str, ...] = ("duration_s", "tail_s", "settle_tolerance_m", "reference")

#: node name -> (SimConfig field holding its core config)
NODE_FIELDS: dict[str, str] = {
    "trajectory_generator": "trajectory",
    "pcsmc_controller": "controller",
    "stage_simulator": "plant",
}

#: Parameters a node declares itself (not in the core dataclasses), as the nodes declare them
#: (nodes/*.py: ``common_specs``, ``host_specs``, ``_specs``; the stage also declares the
#: ``core.safety.SafetyConfig`` names, added below). The node engineers extend these lists. The
#: offline simulator ignores them; any other unknown key under a node is an error.
NODE_ONLY_PARAMETERS: dict[str, tuple[str, ...]] = {
    "trajectory_generator": (
        "use_sim_time",
        "mode",
        "rt_priority",
        "start_from_measured",
        "outage_periods",
        "wait_for_recorder",
        "arm_periods",
        "arm_timeout_s",
        "arm_timeout_action",
        "arm_max_latency_periods",
        "start_lead_periods",
        "start_when_subscribed",
        "wait_for_start",
        "lead_periods",
    ),
    "pcsmc_controller": (
        "use_sim_time",
        "loop_mode",
        "rt_priority",
        "watchdog_periods",
        "wait_for_recorder",
    ),
    "stage_simulator": (
        "use_sim_time",
        "mode",
        "rt_priority",
        "driver",
        "lockstep_timeout_s",
        "real_time_factor",
        "duration_s",
        "exit_when_done",
        "autostart",
        "wait_for_recorder",
        "wait_for_peers",
        "wait_for_move_start",
    ),
    OFFLINE_KEY: (),
}
#: node keys accepted in the file whose parameters the offline simulator does not check at all
UNCHECKED_NODES: tuple[str, ...] = ("bag_recorder", "bag_player")


def _stage_only() -> set[str]:
    names = set(NODE_ONLY_PARAMETERS["stage_simulator"])
    try:
        from .core.safety import SafetyConfig

        names |= set(flat_specs(SafetyConfig))
    except ImportError:  # pragma: no cover - safety is part of the core
        pass
    return names


def _node_only(node: str) -> set[str]:
    if node == "stage_simulator":
        return _stage_only()
    if node == "/**":  # a shared key may carry any node's own parameter
        out: set[str] = set()
        for name in NODE_ONLY_PARAMETERS:
            out |= _node_only(name) if name != "/**" else set()
        return out
    return set(NODE_ONLY_PARAMETERS.get(node, ()))


def _limits_specs() -> dict[str, Any]:
    """``limits.*`` (core.limits.LimitsConfig): shared by every node, under ``/**``."""
    from .core.limits import LimitsConfig

    return flat_specs(LimitsConfig, "limits.")


#: prefix of the stage's delay model (core.timing.DelayConfig) under ``stage_simulator``
DELAY_PREFIX = "delay."


def _delay_cls() -> type:
    from .core.timing import DelayConfig

    return DelayConfig


def _delay_specs() -> dict[str, Any]:
    return flat_specs(_delay_cls(), DELAY_PREFIX)


def _node_classes() -> dict[str, type]:
    from .core.controller import ControllerConfig
    from .core.plant import PlantConfig
    from .core.trajectory import TrajectoryConfig

    return {
        "trajectory_generator": TrajectoryConfig,
        "pcsmc_controller": ControllerConfig,
        "stage_simulator": PlantConfig,
    }


#: the shared parameter names under ``/**``
SHARED_PARAMETERS: tuple[str, ...] = (
    "control_rate_hz",
    "nominal.coarse.a",
    "nominal.coarse.b",
    "nominal.fine.a",
    "nominal.fine.b",
)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings to dotted names, as rcl does for parameter files."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _node_name(key: str) -> str:
    return key if key == "/**" else key.rstrip("/").split("/")[-1]


def load_yaml_sections(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a parameter YAML file: ``{node name: {dotted parameter: value}}``.

    Accepts ``ros__parameters`` under every key (the ``dualstage`` key may also hold the options
    directly). Raises :class:`ConfigurationError` naming the file on a bad structure.
    """
    p = Path(path)
    try:
        tree = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ConfigurationError(f"config file {p}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigurationError(f"config file {p}: not valid YAML ({exc})") from None
    if tree is None:
        tree = {}
    if not isinstance(tree, Mapping):
        raise ConfigurationError(f"config file {p}: expected a mapping of node names at the top")
    sections: dict[str, dict[str, Any]] = {}
    for key, body in tree.items():
        name = _node_name(str(key))
        known = ("/**", *NODE_ONLY_PARAMETERS, *UNCHECKED_NODES)
        if name not in known:
            raise ConfigurationError(
                f"config file {p}: unknown node key {key!r}; expected one of " + ", ".join(known)
            )
        if body is None:
            body = {}
        if not isinstance(body, Mapping):
            raise ConfigurationError(f"config file {p}: {key}: expected a mapping")
        if "ros__parameters" in body:
            extra = sorted(str(k) for k in body if k != "ros__parameters")
            if extra:
                raise ConfigurationError(
                    f"config file {p}: {key}: unexpected key(s) {', '.join(extra)} beside "
                    "ros__parameters"
                )
            params = body["ros__parameters"] or {}
        elif name == OFFLINE_KEY:
            params = body
        else:
            raise ConfigurationError(f"config file {p}: {key}: expected a ros__parameters mapping")
        if not isinstance(params, Mapping):
            raise ConfigurationError(f"config file {p}: {key}.ros__parameters: expected a mapping")
        sections.setdefault(name, {}).update(flatten(params))
    return sections


def sim_config_from_dict(sections: Mapping[str, Mapping[str, Any]], source: str = "config") -> Any:
    """Build a :class:`~dualstage_ros.core.simulate.SimConfig` from parsed sections.

    ``sections`` as returned by :func:`load_yaml_sections`. Values a section leaves out keep the
    defaults of the core dataclasses. Errors name ``source``, the node and the parameter.
    """
    from .core.model import DualStageModel
    from .core.simulate import SimConfig

    classes = _node_classes()
    kwargs: dict[str, Any] = {}
    # shared
    shared = dict(sections.get("/**", {}))
    allowed_shared = set(SHARED_PARAMETERS) | _node_only("/**") | set(_limits_specs())
    _check_unknown(source, "/**", shared, allowed_shared)
    if "control_rate_hz" in shared:
        kwargs["control_rate_hz"] = _num(shared["control_rate_hz"])
    nominal = {k: v for k, v in shared.items() if k.startswith("nominal.")}
    kwargs["nominal"] = _build(source, "/**", DualStageModel, nominal, "nominal.")
    from .core.limits import LimitsConfig

    limits = {k: v for k, v in shared.items() if k.startswith("limits.")}
    kwargs["limits"] = _build(source, "/**", LimitsConfig, limits, "limits.")
    # nodes
    for node, fld in NODE_FIELDS.items():
        values = dict(sections.get(node, {}))
        cls = classes[node]
        allowed = set(flat_specs(cls)) | _node_only(node)
        if node == "stage_simulator" and values.get("driver", "sim") != "sim":
            # a hardware driver declares its own parameters; only the plant's are used offline
            allowed |= set(values)
        if node == "stage_simulator":
            allowed |= set(_delay_specs())
        _check_unknown(source, node, values, allowed)
        core_values = {k: v for k, v in values.items() if k in flat_specs(cls)}
        kwargs[fld] = _build(source, node, cls, core_values, "")
        if node == "stage_simulator":
            delay = {k: v for k, v in values.items() if k in _delay_specs()}
            kwargs["delay"] = _build(source, node, _delay_cls(), delay, DELAY_PREFIX)
    offline = dict(sections.get(OFFLINE_KEY, {}))
    _check_unknown(source, OFFLINE_KEY, offline, set(OFFLINE_PARAMETERS))
    for key in OFFLINE_PARAMETERS:
        if key in offline:
            kwargs[key] = _num(offline[key])
    try:
        return SimConfig(**kwargs)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{source}: {exc}") from None


def _num(v: Any) -> Any:
    """Ints become floats (YAML ``2000`` for a float parameter); anything else unchanged."""
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


def _check_unknown(source: str, node: str, values: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(k for k in values if k not in allowed)
    if unknown:
        raise ConfigurationError(
            f"{source}: {node}: unknown parameter(s) {', '.join(unknown)}; the node declares: "
            + ", ".join(sorted(allowed))
        )


def _build(source: str, node: str, cls: type, values: Mapping[str, Any], prefix: str) -> Any:
    try:
        return from_flat(cls, values, prefix)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{source}: {node}: {exc}") from None


def config_node_only(path: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """The node-only parameters (:data:`NODE_ONLY_PARAMETERS`) a YAML sets under each node key
    (not ``/**``), e.g. the trajectory node's ``lead_periods`` of ``config/realtime_*.yaml``:
    ``dualstage run`` passes them on to the nodes (its own settings win)."""
    p = Path(path) if path is not None else default_config_path()
    out: dict[str, dict[str, Any]] = {}
    for node, values in load_yaml_sections(p).items():
        if node == "/**" or node not in NODE_ONLY_PARAMETERS:
            continue
        own = {
            k: v for k, v in values.items() if k in _node_only(node) and not k.startswith("delay.")
        }
        if own:
            out[node] = own
    return out


def load_sim_config(path: str | Path | None = None) -> Any:
    """Read a parameter YAML into a :class:`~dualstage_ros.core.simulate.SimConfig`.

    ``path`` defaults to the package's ``config/dualstage.yaml`` (:func:`default_config_path`).
    """
    p = Path(path) if path is not None else default_config_path()
    return sim_config_from_dict(load_yaml_sections(p), source=str(p))


def default_config_path(name: str = "dualstage.yaml") -> Path:
    """The package's ``config/<name>`` (default ``dualstage.yaml``).

    The source tree's copy when this module runs from a checkout (``config/`` beside the
    package: an installed share copy may be stale there), else the ament index share directory
    (``<prefix>/share/dualstage_ros/config``) of an installed package, else the share directory
    of the prefix this module is installed in (no ament environment set up).
    """
    src = Path(__file__).resolve().parents[1] / "config" / name
    if src.is_file():
        return src
    try:
        from ament_index_python.packages import (  # type: ignore[import-not-found,unused-ignore]
            get_package_share_directory,
        )

        candidate = Path(get_package_share_directory("dualstage_ros")) / "config" / name
        if candidate.is_file():
            return candidate
    except (ImportError, OSError, LookupError, ValueError):
        pass
    # installed without an ament environment: <prefix>/lib/pythonX.Y/site-packages/dualstage_ros
    # (colcon install or pip data_files) -> <prefix>/share/dualstage_ros/config
    import sys

    here = Path(__file__).resolve()
    for prefix in (here.parents[4] if len(here.parents) > 4 else None, Path(sys.prefix)):
        if prefix is not None:
            candidate = prefix / "share" / "dualstage_ros" / "config" / name
            if candidate.is_file():
                return candidate
    raise ConfigurationError(
        f"config/{name}: not found beside the source tree nor in the ament index share "
        "directory of dualstage_ros; pass --config FILE"
    )


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        parts = key.split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def sim_config_sections(cfg: Any) -> dict[str, Any]:
    """The YAML tree (``/**``, node keys, ``dualstage``) of a SimConfig, every value explicit."""
    shared = {"control_rate_hz": float(cfg.control_rate_hz)}
    shared.update(to_flat(cfg.nominal, "nominal."))
    shared.update(to_flat(cfg.limits, "limits."))
    tree: dict[str, Any] = {"/**": {"ros__parameters": _nest(shared)}}
    for node, fld in NODE_FIELDS.items():
        flat = to_flat(getattr(cfg, fld))
        if node == "stage_simulator":
            flat.update(to_flat(cfg.delay, DELAY_PREFIX))
        tree[node] = {"ros__parameters": _nest(flat)}
    tree[OFFLINE_KEY] = {"ros__parameters": {k: getattr(cfg, k) for k in OFFLINE_PARAMETERS}}
    return tree


def dump_yaml(cfg: Any, header: str = "") -> str:
    """YAML text of a SimConfig that :func:`load_sim_config` reads back to an equal object.

    Every parameter is written explicitly, each with its description, unit and allowed range
    as a comment (from the specs), so the file documents itself. ``header`` lines go on top.
    """
    from .core.model import DualStageModel
    from .core.simulate import SimConfig

    tree = sim_config_sections(cfg)
    _check_finite(tree)
    sim_specs = {k: v for k, v in flat_specs(SimConfig).items() if "." not in k}
    specs: dict[str, dict[str, Any]] = {
        "/**": {"control_rate_hz": sim_specs["control_rate_hz"]},
        OFFLINE_KEY: {k: sim_specs[k] for k in OFFLINE_PARAMETERS},
    }
    specs["/**"].update(flat_specs(DualStageModel, "nominal."))
    specs["/**"].update(_limits_specs())
    for node, cls in _node_classes().items():
        specs[node] = flat_specs(cls)
    specs["stage_simulator"].update(_delay_specs())
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    if not lines:
        lines.append("# dualstage_ros configuration (generated by dualstage_ros.config.dump_yaml)")
    for key, body in tree.items():
        lines.append("")
        lines.append(f"{_scalar(key)}:")
        lines.append("  ros__parameters:")
        _emit(body["ros__parameters"], specs.get(key, {}), "", 4, lines)
    return "\n".join(lines) + "\n"


def _scalar(v: Any) -> str:
    text = yaml.safe_dump(v, default_flow_style=True, width=1000).strip()
    return text[:-4].strip() if text.endswith("\n...") else text.removesuffix("...").strip()


def _emit(
    body: Mapping[str, Any], specs: Mapping[str, Any], prefix: str, indent: int, lines: list[str]
) -> None:
    pad = " " * indent
    for k, v in body.items():
        name = prefix + k
        if isinstance(v, Mapping):
            lines.append(f"{pad}{k}:")
            _emit(v, specs, name + ".", indent + 2, lines)
            continue
        spec = specs.get(name)
        comment = ""
        if spec is not None:
            comment = f"  # {spec.description}; {spec.range_text()}"
        lines.append(f"{pad}{k}: {_scalar(v)}{comment}")


def _check_finite(tree: Any, path: str = "") -> None:
    if isinstance(tree, Mapping):
        for k, v in tree.items():
            _check_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(tree, float) and not math.isfinite(tree):
        raise ConfigurationError(f"{path} = {tree!r}: expected a finite value to write YAML")


#: values of config/dualstage.yaml that are not the core defaults nor tune's output
PACKAGE_OVERRIDES: dict[str, dict[str, Any]] = {}

PACKAGE_HEADER = """\
dualstage_ros: the one configuration of the nodes (ros2 run ... --ros-args --params-file) and
of the offline simulator (dualstage simulate --config). SI units; inputs u normalized to [-1, 1].
Model: the paper (section 6): a1 = 2.146 1/s, b1 = 10.93 m/s^2 (coarse), a2 = 2.695 1/s,
b2 = 40.97 m/s^2 (fine), a 5 mm move. The controller gains are the output of
`dualstage tune --model <the paper's model> --rate 5000` (core/tune.py; reasons below): the
paper's lambda1 = P1 = 100 rad/s, lambda = P = 500 rad/s, a 300 Hz observer corner and the null
motion at the end-point bandwidth. Choices not in the paper (evidence in docs/simulation.md):
  control_rate_hz = 5000: lambda*dt = 0.1 rad/sample (the discrete bound is lambda*dt < 1);
    the 5 mm move tracks within ~1.5 um without input saturation (1 kHz: ~25 um, 15 % saturated).
  observer.q_cutoff_hz = 300: Q(s) corner ~4x the end-point bandwidth (80 Hz), so the observer
    follows the 10-15 Hz disturbances (100 Hz: max |e| 4.6 um, 300 Hz: 2.0 um).
  null motion kp = 2.78e4 1/m, kd = 92.7 s/m: Fig 6 -- peak fine stroke 0.38 vs 2.00 um without
    null motion (0.19 x), max |e| 1.45 vs 1.64 um, RMS e 0.48 vs 0.42 um.
  alpha = 0.9: the reference leaves the feedback 10 % of the input (ERRATA.md).
  Everything else: the core defaults (perturbation set: docs/plant.md).
tune:"""

PACKAGE_FOOTER = """\
Every line: description; allowed range [unit]. Node-only parameters (mode, real_time_factor, ...)
are declared by the nodes; the `dualstage` key holds offline-only run options.
Regenerate after a change of the core defaults or of core/tune.py:
  python -m dualstage_ros.config --write"""


def package_config() -> Any:
    """The package configuration (a SimConfig) and tune's reasons: ``core.tune.tune`` for the
    paper's model at 5 kHz (no delay) on the core defaults + :data:`PACKAGE_OVERRIDES`."""
    import dataclasses

    from .core.model import DualStageModel
    from .core.simulate import SimConfig
    from .core.spec import replace_flat
    from .core.tune import tune

    cfg = SimConfig()
    changes = {
        fld: replace_flat(getattr(cfg, fld), values) for fld, values in PACKAGE_OVERRIDES.items()
    }
    base = dataclasses.replace(cfg, **changes)
    result = tune(DualStageModel(), 5000.0, delay_periods=0, base=base)
    return result


def package_yaml() -> str:
    """The text of ``config/dualstage.yaml`` (:func:`package_config` with its reasons)."""
    result = package_config()
    reasons = "\n".join(f"  {r}" for r in result.reasons)
    header = f"{PACKAGE_HEADER}\n{reasons}\n{PACKAGE_FOOTER}"
    return dump_yaml(result.config, header=header)


#: the shipped configurations of the timer loop (config/realtime_*.yaml): file name ->
#: (SimConfig field -> overrides, trajectory node-only lines, header). Evidence: docs/controller.md
#: "Realtime configurations"; regenerate with python -m dualstage_ros.config --write.
REALTIME_CONFIGS: dict[str, tuple[dict[str, Any], dict[str, Any], str]] = {
    "realtime_1khz.yaml": (
        {
            "control_rate_hz": 1000.0,
            "controller": {
                "lambda_end": 500.0,
                "p_end": 500.0,
                "observer.q_cutoff_hz": 100.0,
                "stability_delay_periods": 0.1,
                "horizon_periods": 5,
            },
        },
        {"lead_periods": 20},
        """\
dualstage_ros: configuration of the timer loop (dualstage run --mode realtime) at 1 kHz, for the
recommended layout at this rate: controller and stage in one process (--compose), the command
computed within the stage's period. The same file runs lockstep and dualstage simulate (its
deterministic prediction). Differences from config/dualstage.yaml (docs/controller.md,
"Realtime configurations"):
  control_rate_hz = 1000, lambda_end = p_end = 500 rad/s (lambda*dt = 0.5 rad/sample),
    observer.q_cutoff_hz = 100 (2*pi*q*dt = 0.63): the 1 kHz gains of docs/controller.md.
  stability_delay_periods = 0.1: the check covers an input delay of 0 .. 0.1 periods (100 us of
    computation/transport latency, composed p50 0.13 ms) with b +-30 %: spectral radius 0.91;
    the largest stable lambda_end = p_end there is 595 rad/s (margin 1.19 in gain).
  horizon_periods = 5: each command carries the next 5 periods of input (the controller's law on
    its nominal rollout), so a late answer or a late tick of up to 4 ms applies the planned input,
    not the held one across the bang-bang switch. Trajectory lead_periods = 20: the reference is
    published 20 ms ahead, so a trajectory process descheduled for up to ~19 ms (seen on a busy
    2-core machine) is still off the critical path of the layout.
  stage_simulator delay.*: none (the answer to sample k drives period k, as on this layout).
Lockstep / simulate: max |e| 5.8 um on the 5 mm move, fine stage within 4.4 um of neutral.""",
    ),
    "realtime_500hz.yaml": (
        {
            "control_rate_hz": 500.0,
            "controller": {
                "lambda_end": 200.0,
                "p_end": 200.0,
                "observer.q_cutoff_hz": 50.0,
                "stability_delay_periods": 0.1,
                "horizon_periods": 3,
            },
        },
        {"lead_periods": 10},
        """\
dualstage_ros: configuration of the timer loop (dualstage run --mode realtime) at 500 Hz, for
three separate processes (trajectory, controller, stage over DDS). The same file runs lockstep
and dualstage simulate (its deterministic prediction). Differences from config/dualstage.yaml
(docs/controller.md, "Realtime configurations"):
  control_rate_hz = 500, lambda_end = p_end = 200 rad/s (lambda*dt = 0.4 rad/sample),
    observer.q_cutoff_hz = 50 (2*pi*q*dt = 0.63).
  stability_delay_periods = 0.1: the check covers an input delay of 0 .. 0.1 periods (200 us)
    with b +-30 %; the largest stable lambda_end = p_end there is 252 rad/s (margin 1.26 in
    gain; 250 rad/s, the lockstep value of docs/controller.md, has no margin with a delay).
  horizon_periods = 3: each command carries the next 3 periods of input, so an answer that misses
    its period (DDS latency p99 1.3 ms here) or a late tick of up to 4 ms applies the planned
    input. Trajectory lead_periods = 10: the reference is published 20 ms ahead (a descheduled
    trajectory process stays off the critical path).
  stage_simulator delay.*: none (an answer within its period drives that period).
Lockstep / simulate: max |e| 27 um on the 5 mm move, fine stage within 14 um of neutral.""",
    ),
}


def realtime_yaml(name: str) -> str:
    """The text of ``config/<name>`` (:data:`REALTIME_CONFIGS`)."""
    import dataclasses

    from .core.simulate import SimConfig
    from .core.spec import replace_flat

    overrides, traj_extra, header = REALTIME_CONFIGS[name]
    cfg = SimConfig()
    changes: dict[str, Any] = {}
    for fld, values in overrides.items():
        if isinstance(values, dict):
            changes[fld] = replace_flat(getattr(cfg, fld), values)
        else:
            changes[fld] = values
    for fld, values in PACKAGE_OVERRIDES.items():
        if fld not in changes:
            changes[fld] = replace_flat(getattr(cfg, fld), values)
    text = dump_yaml(dataclasses.replace(cfg, **changes), header=header)
    anchor = "trajectory_generator:\n  ros__parameters:\n"
    extra = "".join(
        f"    {k}: {_scalar(v)}  # {_NODE_ONLY_DOC[k]}\n" for k, v in traj_extra.items()
    )
    return text.replace(anchor, anchor + extra, 1)


#: one-line descriptions of the node-only lines the realtime files carry (as the nodes declare)
_NODE_ONLY_DOC: dict[str, str] = {
    "lead_periods": "realtime: publish each sample this many control periods ahead of its time "
    "(>= horizon_periods: the command's planned pairs carry the reference's feedforward); "
    "node-only (trajectory_generator); an integer in [1, 32]",
}


def main(argv: list[str] | None = None) -> int:
    """``python -m dualstage_ros.config [--write | --check]``: print, write or check the package
    file against the core defaults + overrides (``--check`` exits 1 when it is stale)."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m dualstage_ros.config", description=main.__doc__)
    ap.add_argument(
        "--write", action="store_true", help="write config/dualstage.yaml and realtime_*.yaml"
    )
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = ap.parse_args(argv)
    cdir = Path(__file__).resolve().parents[1] / "config"
    files = {"dualstage.yaml": package_yaml()}
    files.update({name: realtime_yaml(name) for name in REALTIME_CONFIGS})
    status = 0
    for name, text in files.items():
        path = cdir / name
        if args.write:
            path.write_text(text)
            print(f"wrote {path}")
        elif args.check:
            current = path.read_text() if path.is_file() else ""
            if current != text:
                print(f"{path} is stale: python -m dualstage_ros.config --write", file=sys.stderr)
                status = 1
            else:
                print(f"{path} is current")
        elif name == "dualstage.yaml":
            sys.stdout.write(text)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
