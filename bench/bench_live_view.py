"""Live-view benchmark: the loop's timing and tracking with and without ``--live`` (Foxglove).

Run:  .venv/bin/python bench/bench_live_view.py [--seconds 20] [--rounds 3] [--rate 1000]
                                                [--layouts composed separate] [--decimation 1]

Each round runs, back to back under the same machine load (so the spread between rounds shows
how much is the machine, not the view):

1. ``off``:   ``dualstage run --mode realtime --rate R`` (recorded, as a user runs it);
   (``--config``, default the package's realtime configuration of the rate,
   ``config/realtime_1khz.yaml`` at 1 kHz, else ``bench_loop.bench_config``);
2. ``live``:  the same with ``--live 0`` and one WebSocket client (test/foxglove_client.py, in this
   process) subscribed to every channel for the whole run;
3. ``flood``: as ``live``, plus a second client that, in a loop, connects, sends 300 requests
   (subscribe, unsubscribe, getParameters, malformed JSON, unknown ops and opcodes) and drops the
   socket without a close handshake.

Figures per run: achieved loop rate, state->command latency p99, deadline-miss fraction (the
stage's), max |e| and rms e over the run (the bag's report), CPU of the live_view process, and the
fraction of ``joint_states`` samples the subscribed client received (from their stamps: received
/ (stamp span / period + 1)). Printed as a table, worst over the rounds per variant and the
ratios live / off, flood / off; ``--json-out`` writes every run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_loop import bench_config  # noqa: E402
from foxglove_client import FoxgloveClient  # noqa: E402

from dualstage_ros.bag.cdr import decode_joint_state  # noqa: E402

DUALSTAGE = Path(sys.executable).parent / "dualstage"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


class _Subscriber(threading.Thread):
    """A client subscribed to every channel until stopped (keeps only joint_states stamps)."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.stop = threading.Event()
        self.stamps: list[int] = []
        self.frames = 0
        self.error = ""

    def run(self) -> None:
        try:
            c = FoxgloveClient(f"ws://127.0.0.1:{self.port}", max_per_channel=0).connect()
            c.pump(0.3)
            c.subscribe_all()
            js = [cid + 1000 for cid, ch in c.channels.items() if ch["topic"] == "/joint_states"]
            orig = c._handle

            def handle(frame: str | bytes) -> None:
                if isinstance(frame, bytes) and frame[0] == 1:
                    self.frames += 1
                    if int.from_bytes(frame[1:5], "little") in js:
                        self.stamps.append(decode_joint_state(frame[13:]).stamp_ns)
                orig(frame)

            c._handle = handle  # type: ignore[method-assign]
            while not self.stop.is_set() and c.closed_by_server is None:
                c.pump(0.2)
            c.close()
        except Exception as exc:  # reported in the figures
            self.error = repr(exc)


class _Flooder(threading.Thread):
    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.stop = threading.Event()
        self.rounds = 0
        self.error = ""

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                c = FoxgloveClient(f"ws://127.0.0.1:{self.port}").connect(timeout_s=5)
                c.pump(0.02)
                assert c.ws is not None
                cids = list(c.channels) or [0]
                for i in range(300):
                    k = i % 6
                    if k == 0:
                        c.send(
                            "subscribe", subscriptions=[{"id": i, "channelId": cids[i % len(cids)]}]
                        )
                    elif k == 1:
                        c.send("unsubscribe", subscriptionIds=[i - 1])
                    elif k == 2:
                        c.send("getParameters", parameterNames=[], id=str(i))
                    elif k == 3:
                        c.ws.send("{not json")
                    elif k == 4:
                        c.send("no_such_op")
                    else:
                        c.ws.send(b"\x07\x00")
                sock = c.ws.socket
                sock.shutdown(socket.SHUT_RDWR)
                sock.close()
                self.rounds += 1
            except Exception as exc:
                self.error = repr(exc)
                time.sleep(0.1)


def _config(args: argparse.Namespace, work: Path) -> Path:
    """``--config``, else the package's realtime configuration of the rate when it has one
    (config/realtime_1khz.yaml, realtime_500hz.yaml), else ``bench_loop.bench_config``."""
    if args.config:
        return Path(args.config).resolve()
    shipped = ROOT / "config" / f"realtime_{args.rate / 1000:g}khz.yaml"
    if args.rate == 500:
        shipped = ROOT / "config" / "realtime_500hz.yaml"
    return shipped if shipped.is_file() else bench_config(work, args.rate)


def one_run(variant: str, args: argparse.Namespace, layout: str, work: Path) -> dict[str, Any]:
    out = work / f"{variant}-{layout}-{time.monotonic_ns()}"
    targets = [str(x) for x in [0.005, 0.0] * 20]
    cmd = [
        str(DUALSTAGE),
        "run",
        "--mode",
        "realtime",
        "--rate",
        str(args.rate),
        "--duration",
        str(args.seconds),
        "--target",
        *targets,
        "--json",
        "--quiet",
        "--out",
        str(out),
        "--timeout",
        str(args.seconds * 6 + 120),
        "--config",
        str(_config(args, work)),
    ]
    if layout == "composed":
        cmd.append("--compose")
    if variant != "off":
        cmd += ["--live", "0"]
    env = _env()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=work)
    threads: list[Any] = []
    sub = None
    try:
        if variant != "off":
            ready = out / "logs" / "live_view.ready"
            while not ready.exists() and proc.poll() is None:
                time.sleep(0.02)
            port = int(ready.read_text())
            sub = _Subscriber(port)
            threads.append(sub)
            if variant == "flood":
                threads.append(_Flooder(port))
            for t in threads:
                t.start()
        stdout, stderr = proc.communicate(timeout=args.seconds * 6 + 180)
    finally:
        for t in threads:
            t.stop.set()
        for t in threads:
            t.join(timeout=10)
        if proc.poll() is None:
            proc.kill()
    if proc.returncode != 0:
        raise RuntimeError(f"{variant} {layout}: rc {proc.returncode}: {stderr.decode()[-2000:]}")
    metrics = json.loads(stdout)
    stats = json.loads((out / "stats.json").read_text())
    row: dict[str, Any] = {
        "variant": variant,
        "layout": layout,
        "achieved_hz": stats.get("achieved_hz"),
        "latency_p99_ms": stats.get("latency_p99_ms"),
        "deadline_miss_fraction": stats.get("deadline_miss_fraction") or 0.0,
        "deadline_misses": stats.get("deadline_misses"),
        "steps": stats.get("steps"),
        "max_abs_error_um": metrics["max_abs_error_m"] * 1e6,
        "rms_error_um": metrics["rms_error_m"] * 1e6,
        "cpu_live_view": stats.get("cpu_percent", {}).get("live_view"),
        "cpu": stats.get("cpu_percent", {}),
    }
    if sub is not None:
        period = round(1e9 / args.rate)
        st = sub.stamps
        expected = (st[-1] - st[0]) // period + 1 if st else 0
        row["client_js_received"] = len(st)
        row["client_js_fraction"] = len(st) / expected if expected else 0.0
        row["client_frames"] = sub.frames
        row["client_error"] = sub.error
    if variant == "flood":
        row["flood_rounds"] = threads[1].rounds
    shutil.rmtree(out / "bag", ignore_errors=True)  # keep the disk use bounded
    return row


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--layouts", nargs="+", default=["composed"], choices=["composed", "separate"])
    ap.add_argument("--variants", nargs="+", default=["off", "live", "flood"])
    ap.add_argument("--config", help="parameter YAML (default: config/realtime_<rate>.yaml)")
    ap.add_argument("--json-out")
    args = ap.parse_args()
    print(
        f"machine: nproc {os.cpu_count()}, {platform.processor() or platform.machine()}, "
        f"{platform.release()}, load {os.getloadavg()[0]:.1f} at start",
        flush=True,
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        for r in range(args.rounds):
            for layout in args.layouts:
                for variant in args.variants:
                    row = one_run(variant, args, layout, Path(tmp))
                    row["round"] = r
                    row["load"] = os.getloadavg()[0]
                    rows.append(row)
                    print(
                        f"round {r} {layout:8s} {variant:5s}: {_fmt(row['achieved_hz'], 1)} Hz, "
                        f"p99 {_fmt(row['latency_p99_ms'])} ms, misses "
                        f"{100 * row['deadline_miss_fraction']:.2f} %, max|e| "
                        f"{row['max_abs_error_um']:.1f} um, rms e {row['rms_error_um']:.2f} um, "
                        f"view CPU {_fmt(row['cpu_live_view'], 0)} %, client js "
                        f"{_fmt(row.get('client_js_fraction'), 4)}, load {row['load']:.1f}",
                        flush=True,
                    )
    print("\nworst over the rounds (max misses, max |e|, max rms e, min client fraction):")
    for layout in args.layouts:
        worst: dict[str, dict[str, float]] = {}
        for variant in args.variants:
            rs = [x for x in rows if x["layout"] == layout and x["variant"] == variant]
            worst[variant] = {
                "misses": max(x["deadline_miss_fraction"] for x in rs),
                "misses_min": min(x["deadline_miss_fraction"] for x in rs),
                "max_e": max(x["max_abs_error_um"] for x in rs),
                "max_e_min": min(x["max_abs_error_um"] for x in rs),
                "rms_e": max(x["rms_error_um"] for x in rs),
                "client": min((x.get("client_js_fraction", 1.0) for x in rs), default=1.0),
            }
            w = worst[variant]
            print(
                f"  {layout:8s} {variant:5s}: misses {100 * w['misses_min']:.2f}-"
                f"{100 * w['misses']:.2f} %, max|e| {w['max_e_min']:.1f}-{w['max_e']:.1f} um, "
                f"rms e <= {w['rms_e']:.2f} um, client js >= {w['client']:.4f}"
            )
        for v in args.variants:
            if v != "off" and "off" in worst:
                ratio_max = worst[v]["max_e"] / worst["off"]["max_e"]
                ratio_rms = worst[v]["rms_e"] / worst["off"]["rms_e"]
                print(
                    f"  {layout:8s} {v}/off: max|e| ratio {ratio_max:.2f}, "
                    f"rms e ratio {ratio_rms:.2f}"
                )
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
