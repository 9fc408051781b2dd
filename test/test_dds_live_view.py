"""``dualstage run --live``: an independent Foxglove WebSocket client (test/foxglove_client.py,
on ``websockets``) against the live_view node beside a realtime loop over real DDS.

One run (realtime, 1 kHz, composed, recorded) checks:
- the protocol: subprotocol ``foxglove.sdk.v1``, server info with the parameters capability,
  every contract topic advertised as ``cdr`` with its ``ros2msg`` schema, the derived channels as
  ``json`` with a ``jsonschema``; subscribe; binary message-data frames;
- the payloads: decoded with mcap_ros2's decoder built from the *advertised* schema text, they
  are the contract's messages, byte-identical to the bag's message of the same stamp; the derived
  error equals (y1 + y2) - y_r of the bag's joint_states and reference of that stamp;
- the controller's parameters: get lists them as ``/pcsmc_controller.<name>``; a valid set is
  applied (the controller's value changes, a client subscribed to it gets the update from
  ``/parameter_events``), an out-of-range one is refused with the controller's reason naming the
  parameter and the range, the value unchanged;
- clients that connect, flood requests and drop the connection do not stop the view or the
  loop: the main client keeps receiving after them, and the run ends with status 0 (a child
  that dies fails the run).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic
from numpy.testing import assert_allclose

sys.path.insert(0, str(Path(__file__).resolve().parent))
from foxglove_client import FoxgloveClient

from dualstage_ros.bag import iter_messages
from dualstage_ros.bag.cdr import decode_joint_state

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
DOMAIN = 87

pytestmark = pytest.mark.timeout(240)

CONTRACT = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/reference": "sensor_msgs/msg/JointState",
    "/command": "std_msgs/msg/Float64MultiArray",
    "/controller_state": "std_msgs/msg/Float64MultiArray",
    "/goal": "std_msgs/msg/Float64",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
DERIVED = ("/live/error", "/live/fine_stroke", "/live/perturbation")


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _flood(port: int, rounds: int = 5, requests: int = 300) -> None:
    """Clients that connect, send a burst of (valid and bad) requests, and drop the socket
    without a close handshake."""
    for r in range(rounds):
        c = FoxgloveClient(f"ws://127.0.0.1:{port}").connect()
        c.pump(0.05)
        assert c.ws is not None
        cids = list(c.channels)
        for i in range(requests):
            k = i % 6
            if k == 0:
                c.send("subscribe", subscriptions=[{"id": i, "channelId": cids[i % len(cids)]}])
            elif k == 1:
                c.send("unsubscribe", subscriptionIds=[i - 1])
            elif k == 2:
                c.send("getParameters", parameterNames=[], id=f"f{r}-{i}")
            elif k == 3:
                c.ws.send("{not json")
            elif k == 4:
                c.send("no_such_op", x=1)
            else:
                c.ws.send(b"\x07\x00")  # unknown binary opcode
        sock = c.ws.socket
        sock.shutdown(socket.SHUT_RDWR)  # abrupt: no close frame
        sock.close()
        c.ws = None


def _config_without_load_trips(tmp_path: Path) -> Path:
    """``config/realtime_1khz.yaml`` with the following-error and loop-health trips off: this
    test loads the machine on purpose (a flooding client beside a 1 kHz loop), which can break
    the loop's timing enough for the safety envelope to stop it (docs/hardware.md); what is
    tested here is the view, so the loop must run to the end (travel limits stay on)."""
    import re

    text = (ROOT / "config" / "realtime_1khz.yaml").read_text()
    text, n = re.subn(
        r"enabled: true(  # trip on (a following error|a broken real-time loop))",
        r"enabled: false\1",
        text,
    )
    assert n == 2, "the limits section of config/realtime_1khz.yaml changed"
    path = tmp_path / "realtime_1khz_no_load_trips.yaml"
    path.write_text(text)
    return path


def test_live_view_serves_the_loop_to_an_independent_client(tmp_path: Path) -> None:
    out = tmp_path / "run"
    run = subprocess.Popen(
        [
            str(DUALSTAGE),
            "run",
            "--mode",
            "realtime",
            # the package's 1 kHz configuration (config/dualstage.yaml is tuned for 5 kHz: its
            # null motion is unstable at 1 kHz and the controller refuses it), without the
            # load-sensitive trips (_config_without_load_trips)
            "--config",
            str(_config_without_load_trips(tmp_path)),
            "--compose",
            "--duration",
            "6",
            # no arming: the view is under test, not the loop's timing (a machine that cannot
            # give 200 clean 1 kHz periods in a row would hold the move to the --timeout)
            "--arm-periods",
            "0",
            "--live",
            "0",
            "--json",
            "--quiet",
            "--out",
            str(out),
            "--domain-id",
            str(DOMAIN),
            "--timeout",
            "180",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=_clean_env(),
        cwd=tmp_path,
    )
    client = None
    try:
        ready = out / "logs" / "live_view.ready"
        deadline = time.monotonic() + 90
        while not ready.exists():
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "live_view never listened"
            time.sleep(0.05)
        port = int(ready.read_text())
        client = FoxgloveClient(f"ws://127.0.0.1:{port}").connect()
        client.pump(0.5)
        assert "parameters" in client.server_info["capabilities"]
        topics = {c["topic"]: c for c in client.channels.values()}
        assert set(CONTRACT) | set(DERIVED) <= set(topics), set(topics)
        for topic, msgtype in CONTRACT.items():
            ch = topics[topic]
            assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == (
                "cdr",
                msgtype,
                "ros2msg",
            )
        for topic in DERIVED:
            assert topics[topic]["encoding"] == "json"
            assert topics[topic]["schemaEncoding"] == "jsonschema"
            json.loads(topics[topic]["schema"])
        client.subscribe_all()

        # parameters: read all, set a valid and an out-of-range value
        client.send("getParameters", parameterNames=[], id="all")
        got = client.wait_for(lambda m: m.get("id") == "all", 15)
        params = {p["name"]: p["value"] for p in got["parameters"]}
        assert params["/pcsmc_controller.lambda_end"] == pytest.approx(500.0)
        assert params["/pcsmc_controller.watchdog_periods"] == 10
        client.send(
            "subscribeParameterUpdates", parameterNames=["/pcsmc_controller.watchdog_periods"]
        )
        client.send(
            "setParameters",
            parameters=[
                {"name": "/pcsmc_controller.watchdog_periods", "value": 25},
                {"name": "/pcsmc_controller.lambda_end", "value": 500},  # int for a double
            ],
            id="ok",
        )
        ok = client.wait_for(lambda m: m.get("id") == "ok", 15)
        assert {p["name"]: p["value"] for p in ok["parameters"]} == {
            "/pcsmc_controller.watchdog_periods": 25,
            "/pcsmc_controller.lambda_end": 500.0,
        }
        update = client.wait_for(lambda m: m.get("op") == "parameterValues" and "id" not in m, 15)
        assert update["parameters"] == [{"name": "/pcsmc_controller.watchdog_periods", "value": 25}]
        client.send(
            "setParameters",
            parameters=[{"name": "/pcsmc_controller.watchdog_periods", "value": 0}],
            id="bad",
        )
        bad = client.wait_for(lambda m: m.get("id") == "bad", 15)
        assert bad["parameters"] == [{"name": "/pcsmc_controller.watchdog_periods", "value": 25}]
        status = client.wait_for(lambda m: m.get("op") == "status", 5)
        assert "watchdog_periods" in status["message"] and "1000" in status["message"]
        client.send("getParameters", parameterNames=["/pcsmc_controller.watchdog_periods"], id="g")
        again = client.wait_for(lambda m: m.get("id") == "g", 15)
        assert again["parameters"] == [{"name": "/pcsmc_controller.watchdog_periods", "value": 25}]

        until = time.monotonic() + 60  # the stage's loop starts once its peers are matched
        while client.counts["/joint_states"] < 200 and time.monotonic() < until:
            client.pump(0.2)
        before = client.counts["/joint_states"]
        assert before > 0, dict(client.counts)
        _flood(port)
        while run.poll() is None and client.closed_by_server is None:
            client.pump(0.3)  # keep receiving until the run ends (it stops the view)
        after = client.counts["/joint_states"]
        assert after > before + 100, (before, after)  # still served after the floods
    finally:
        if client is not None:
            client.close()
        try:
            stdout, stderr = run.communicate(timeout=150)
        except subprocess.TimeoutExpired:
            run.terminate()
            stdout, stderr = run.communicate(timeout=60)
    assert run.returncode == 0, stderr.decode()[-3000:]
    log = (out / "logs" / "live_view.log").read_text()
    assert "Traceback" not in log and "Fatal" not in log, log[-3000:]
    metrics = json.loads(stdout)
    assert metrics["samples"] > 1000

    # payloads: decode with the advertised schemas; compare with the bag
    chans = {c["topic"]: c for c in client.channels.values()}

    def decoder(topic: str):
        c = chans[topic]
        return generate_dynamic(c["schemaName"], c["schema"])[c["schemaName"]]

    bag = {}
    for m in iter_messages(out / "bag", topics=["/joint_states", "/reference"]):
        stamp = decode_joint_state(m.data).stamp_ns
        bag[(m.topic, stamp)] = m.data
    js_dec = decoder("/joint_states")
    live_js = client.messages["/joint_states"]
    assert len(live_js) > 1000
    stamps = []
    for rec in live_js:
        msg = js_dec(rec.payload)
        assert list(msg.name) == ["coarse", "fine"] and len(msg.position) == 2
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        stamps.append(stamp)
        assert bag[("/joint_states", stamp)] == rec.payload  # forwarded byte for byte
    assert stamps == sorted(set(stamps))  # in order, no duplicate
    bag_js = sorted(s for (t, s) in bag if t == "/joint_states")
    span = [s for s in bag_js if stamps[0] <= s <= stamps[-1]]
    received = len(stamps) / len(span)
    print(f"joint_states over the WebSocket: {len(stamps)} of {len(span)} ({received:.2%})")
    assert received > 0.5, received  # best-effort readers; the bench measures the fraction

    ref = decoder("/reference")(client.messages["/reference"][0].payload)
    assert list(ref.name) == ["endpoint"] and len(ref.position) == 1
    cmd = decoder("/command")(client.messages["/command"][0].payload)
    # [u1, u2] (x the horizon of a horizon command, dim[2]); dim[1] echoes the stamp
    assert len(cmd.data) >= 2 and len(cmd.data) % 2 == 0 and cmd.layout.dim[1].label == "stamp"
    cs = decoder("/controller_state")(client.messages["/controller_state"][0].payload)
    assert "psi_hat1" in cs.layout.dim[0].label.split(",")

    # derived error = (y1 + y2) - y_r of the bag's samples of the same stamp
    checked = 0
    for rec in client.messages["/live/error"]:
        e = json.loads(rec.payload)
        st = e["header"]["stamp"]
        stamp = st["sec"] * 1_000_000_000 + st["nsec"]
        js = decode_joint_state(bag[("/joint_states", stamp)])
        assert_allclose(e["y_um"], (js.position[0] + js.position[1]) * 1e6, rtol=1e-12)
        assert_allclose(e["e_um"], e["y_um"] - e["y_ref_um"], rtol=1e-9, atol=1e-9)
        r = bag.get(("/reference", stamp))
        if e["ref_exact"] and r is not None:
            assert_allclose(e["y_ref_um"], decode_joint_state(r).position[0] * 1e6, rtol=1e-12)
            checked += 1
    assert checked > 100
    # the view's own health on /diagnostics (served to the client like every contract topic)
    diag = decoder("/diagnostics")
    mine = [
        {kv.key: kv.value for kv in st.values}
        for rec in client.messages["/diagnostics"]
        for st in diag(rec.payload).status
        if st.name == "/live_view"
    ]
    assert mine, "no /diagnostics status of /live_view"
    assert int(mine[-1]["received./joint_states"]) > 0 and "dropped_samples" in mine[-1]
    got_js, lost_js = mine[-1]["received./joint_states"], mine[-1]["dropped_samples"]
    print(f"view: received {got_js}, dropped {lost_js}")
    pert = json.loads(client.messages["/live/perturbation"][-1].payload)
    assert {"psi_hat1", "psi_hat2"} <= set(pert)
    # message-data frames carry the log time (ns, wall clock of the view)
    assert abs(live_js[-1].log_time_ns * 1e-9 - time.time()) < 600


def test_live_view_refuses_a_port_in_use_with_a_clear_error(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 1), AMENT_PREFIX_PATH=sys.prefix)
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "dualstage_ros.nodes.live_view",
                "--ros-args",
                "-p",
                f"port:={port}",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
        )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"cannot serve on 127.0.0.1:{port}" in proc.stderr, proc.stderr


def test_lockstep_with_the_live_view_equals_the_offline_simulator(tmp_path: Path) -> None:
    """The view is one more (best-effort) reader: a lockstep run with it gives exactly the
    metrics of ``dualstage simulate`` (tolerances of test_dds_run: 1e-9, times 1e-6 s)."""
    common = {"capture_output": True, "text": True, "env": _clean_env(), "cwd": tmp_path}
    sim = subprocess.run([str(DUALSTAGE), "simulate", "--json"], timeout=120, **common)
    assert sim.returncode == 0, sim.stderr
    run = subprocess.run(
        [
            str(DUALSTAGE),
            "run",
            "--live",
            "0",
            "--json",
            "--quiet",
            "--out",
            str(tmp_path / "r"),
            "--domain-id",
            str(DOMAIN + 2),
            "--timeout",
            "150",
        ],
        timeout=200,
        **common,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "r" / "logs" / "live_view.ready").exists()
    want, got = json.loads(sim.stdout), json.loads(run.stdout)
    # the keys of `dualstage simulate`, plus the loop timing of the run (added, none renamed)
    from dualstage_ros.core.metrics import LOOP_TIMING_KEYS

    assert set(got) - set(want) == set(LOOP_TIMING_KEYS) and set(want) <= set(got)
    for key, w in want.items():
        g = got[key]
        if w is None or isinstance(w, bool):
            assert g == w, key
        elif key.endswith("_s"):
            assert g == pytest.approx(w, abs=1e-6), key
        else:
            assert g == pytest.approx(w, abs=1e-9, rel=1e-9), key
