"""Bag benchmark: writer throughput and recorder throughput / drops over real DDS.

    .venv/bin/python bench/bench_bag.py [--seconds S] [--rates 1000 2000 5000] [--domain-id N]

1. Writer (no DDS): ``BagWriter.write`` of raw CDR ``joint_states`` payloads, messages/s, per
   chunk compression.
2. Recorder over DDS: a ``bag_recorder`` process records 3 contract topics (joint_states,
   reference, command) published by a separate process at each loop rate for ``--seconds``;
   reported: achieved publish rate, messages published vs. recorded (drops), recorded messages/s
   and the recorder's CPU use. ``flood`` publishes as fast as the publisher can.
Prints a Markdown table (and ``--json`` one JSON object).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dualstage_ros.bag import BagWriter, bag_info  # noqa: E402
from dualstage_ros.bag.cdr import encode_joint_state  # noqa: E402


def bench_writer(n: int = 60000) -> dict[str, float]:
    """Messages/s of BagWriter.write per compression (payload ~ a contract joint_states)."""
    out: dict[str, float] = {}
    payloads = [
        encode_joint_state(k * 1_000_000, ["coarse", "fine"], [k * 1e-6, 0.0], [], [0.1, 0.2])
        for k in range(1000)
    ]
    for comp in ("none", "zstd", "lz4"):
        with tempfile.TemporaryDirectory() as tmp:
            w = BagWriter(Path(tmp) / "b", compression=comp)
            w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
            t0 = time.perf_counter()
            for k in range(n):
                w.write("/joint_states", payloads[k % 1000], k * 1_000_000)
            w.close()
            out[comp] = n / (time.perf_counter() - t0)
    return out


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def bench_recorder(
    rate: float, seconds: float, domain: int, tmp: Path, pub_depth: int = 100
) -> dict[str, Any]:
    """Record 3 topics published at ``rate`` Hz (``inf``: flood) for ``seconds``.

    The publishers are reliable keep-last ``pub_depth`` (100: the original contract depth, the
    least slack a slow reader gets).
    """
    env = _env(domain)
    bag = tmp / f"bag_{int(rate) if rate != float('inf') else 'flood'}"
    ready = tmp / (bag.name + ".ready")
    rec_log = open(tmp / (bag.name + ".rec.log"), "wb")  # noqa: SIM115
    rec = subprocess.Popen(
        [sys.executable, "-m", "dualstage_ros.nodes.bag_recorder", "--ros-args",
         "-p", f"output:={bag}", "-p", f"ready_file:={ready}",
         "-p", "topics:=[joint_states,reference,command]"],
        env=env, cwd=tmp, stdout=rec_log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    pub: subprocess.Popen[bytes] | None = None
    try:
        deadline = time.monotonic() + 30
        while not ready.exists():
            if rec.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("recorder did not start")
            time.sleep(0.05)
        count = int(seconds * (rate if rate != float("inf") else 20000))
        pub_rate = rate if rate != float("inf") else 1e9
        pub = subprocess.Popen(
            [sys.executable, "-m", "dualstage_ros.bag.synthetic", "--rate", str(pub_rate),
             "--count", str(count), "--linger-s", "1.0", "--depth", str(pub_depth)],
            env=env, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )  # fmt: skip
        ps = psutil.Process(rec.pid)
        cpu0 = ps.cpu_times()
        w0 = time.monotonic()
        stdout, _ = pub.communicate(timeout=seconds * 10 + 60)
        cpu1 = ps.cpu_times()
        wall = time.monotonic() - w0
        line = stdout.decode().strip().splitlines()[-1]
        res = json.loads(line)
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
        info = bag_info(bag)
        published = sum(res["published"].values())
        recorded = info.message_count
        elapsed = float(res["elapsed_s"])
        cpu = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
        return {
            "rate_hz": rate,
            "achieved_hz": res["published"]["joint_states"] / elapsed,
            "published": published,
            "recorded": recorded,
            "dropped": published - recorded,
            "recorded_msgs_per_s": recorded / elapsed,
            "recorder_cpu_percent": 100.0 * cpu / wall,
        }
    finally:
        for p in (pub, rec):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        rec_log.close()


def run_bench(
    seconds: float = 5.0,
    rates: tuple[float, ...] = (1000.0, 2000.0, 5000.0),
    domain_id: int | None = None,
    flood: bool = True,
    pub_depth: int = 100,
) -> dict[str, Any]:
    """All figures as one dict (callable from bench/bench_loop.py for a combined run)."""
    from dualstage_ros import rosenv

    lease = rosenv.lease_domain_id(domain_id)
    try:
        writer = bench_writer()
        rows = []
        with tempfile.TemporaryDirectory(prefix="dualstage-bench-bag-") as tmp:
            for r in [*rates, *([float("inf")] if flood else [])]:
                rows.append(bench_recorder(r, seconds, lease.domain_id, Path(tmp), pub_depth))
    finally:
        lease.release()
    return {
        "writer_msgs_per_s": writer,
        "recorder": rows,
        "seconds": seconds,
        "pub_depth": pub_depth,
    }


def format_results(res: dict[str, Any]) -> str:
    """Markdown table of :func:`run_bench` results."""
    lines = [f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}", ""]
    lines.append("BagWriter.write (raw CDR joint_states, no DDS):")
    for comp, v in res["writer_msgs_per_s"].items():
        lines.append(f"  {comp:5s} {v:10.0f} msg/s")
    lines += [
        "",
        f"bag_recorder over DDS, 3 topics, {res['seconds']:g} s per rate, publishers reliable "
        f"keep-last {res.get('pub_depth', 100)}:",
        "",
        "| loop rate | achieved | published | recorded | dropped | recorded msg/s | rec CPU |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in res["recorder"]:
        rate = "flood" if row["rate_hz"] == float("inf") else f"{row['rate_hz']:.0f} Hz"
        lines.append(
            f"| {rate} | {row['achieved_hz']:.0f} Hz | {row['published']} | {row['recorded']} | "
            f"{row['dropped']} | {row['recorded_msgs_per_s']:.0f} | "
            f"{row['recorder_cpu_percent']:.0f} % |"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0, 5000.0])
    ap.add_argument("--no-flood", action="store_true")
    ap.add_argument("--domain-id", type=int, default=None, help="default: a free one")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pub-depth", type=int, default=100, help="publishers' keep-last depth")
    args = ap.parse_args()
    res = run_bench(
        args.seconds, tuple(args.rates), args.domain_id, not args.no_flood, args.pub_depth
    )
    if args.json:
        for row in res["recorder"]:
            if row["rate_hz"] == float("inf"):
                row["rate_hz"] = "flood"
        print(json.dumps(res))
    else:
        print(format_results(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
