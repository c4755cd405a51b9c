"""A rallypoint vehicle from docs/ alone (Zenoh, msgpack, struct; no rallypoint import):
``python tests/third_party_vehicle.py runs/<run-id>/vehicle-<i>.json`` runs the paper's law
in a lockstep run as docs/wire.md "A vehicle of your own" (below: "own" and its item) says.
Exit 0 when the launcher says stop, 1 on a stall or a lost launcher."""

from __future__ import annotations

import itertools
import json
import struct
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import msgpack
import zenoh

brief = json.loads(Path(sys.argv[1]).read_text())  # docs/runtime.md "A vehicle's brief"
run, g = brief["run"], brief["gains"]
ME, TS, STEPS, TOKEN = brief["id"], run["sample_period"], run["steps"], run["run_token"]
NBRS = [(int(j), float(a)) for j, a in brief["neighbours"]]
B, NZ = float(brief["b"]), len(g["C_d"])
LEADER = run["has_leader"] and B > 0  # own 2: only a b_i > 0 vehicle hears the leader
P = f"rallypoint/{run['fleet']}"  # docs/wire.md "Key space": every key under the prefix
if run["clock"] != "lockstep":
    sys.exit("third_party_vehicle: lockstep runs only")

# docs/wire.md "Fast layout": 0xC1, layout version 1, the type; little-endian, no padding.
TAG, VERSION = 0xC1, 1
SENSOR = struct.Struct("<BBBqdd")  # type 1 sensor: k, t, yr; type 4 reference: k, t, x0
CONTROL = struct.Struct("<BBBIqdd")  # type 3: vehicle, k, t, u
ESTIMATE = struct.Struct(f"<BBBIqddddB{NZ}d")  # type 2: vehicle, k, t, x, vel, u, nz, z…

# docs/runtime.md "A vehicle's brief": run.zenoh -> Zenoh configuration keys, in this order.
z = run["zenoh"]
config = zenoh.Config.from_file(z["config_file"]) if z.get("config_file") else zenoh.Config()
for key, value in [
    ("mode", z.get("mode", "peer")),
    ("listen/endpoints", z.get("listen")),
    ("connect/endpoints", z.get("connect")),
    ("scouting/multicast/enabled", z.get("multicast_scouting", False)),
    ("scouting/gossip/enabled", z.get("gossip", True)),
    ("transport/link/tx/lease", max(1, round(z.get("lease_s", 1.0) * 1000))),  # ms
    *((k.replace(".", "/"), v) for k, v in z.get("extra", {}).items()),
]:
    if value is not None and value != []:  # an empty endpoint list keeps the default
        config.insert_json5(key, json.dumps(value))

lock = threading.Lock()
inputs: dict[str, dict[int, tuple[Any, ...]]] = {f"v{j}": {} for j, _ in NBRS}  # own 4:
inputs |= {"sensor": {}, **({"leader": {}} if LEADER else {})}  # every input, by stamp
est = [float(a) for a in brief["observer0"]]  # ê_i[0] = observer0 (own 3)
state: dict[str, Any] = {"k": None, "rejects": 0, "starts": [], "code": 0}
recent: dict[str, deque[bytes]] = {"estimate": deque(maxlen=2), "control": deque(maxlen=2)}
started, stopped, finished = threading.Event(), threading.Event(), threading.Event()
subs: list[Any] = []
alive: set[str] = set()


def subscribe(key: str, layout: struct.Struct, head: tuple[int, ...], name: str) -> None:
    """Records by stamp, the first copy of each (own 4); anything else is a reject."""

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            got = layout.unpack(sample.payload.to_bytes())
        except struct.error:
            got = ()
        with lock:
            if got[: len(head)] != head:  # header, and an estimate's id = the key's
                state["rejects"] += 1
            elif (k := got[len(head)]) < STEPS:  # stamps >= steps feed no step (own 4)
                inputs[name].setdefault(k, got[len(head) + 2 :])  # after k and t
                advance()

    subs.append(session.declare_subscriber(key, on_sample))


def on_run(sample: zenoh.Sample) -> None:  # docs/wire.md "start", "stop": the run's token
    msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
    if msg.get("v") == 1 and msg.get("token") == TOKEN:
        (started if msg.get("type") == "start" else stopped).set()


def publish(key: str, payload: bytes) -> None:
    recent[key].append(payload)  # the last two, for the lockstep re-sends (own 4)
    pubs[key].put(payload)


def share(k: int, u: float) -> bytes:  # own 3, 4: the estimate record stamped k
    return ESTIMATE.pack(TAG, VERSION, 2, ME, k, k * TS, est[0], est[1], u, NZ, *est[2:])


def advance() -> None:
    """Run every step whose inputs stamped k are all in (lock held; own 4)."""
    global est
    k = state["k"]
    while k is not None and k < STEPS and all(k in box for box in inputs.values()):
        state["starts"].append(time.monotonic())
        x, v, zs, g1, g2 = est[0], est[1], est[2:], g["g1"], g["g2"]
        y = g1 * x + g2 * v
        sx = sv = sy = 0.0
        for j, a in NBRS:  # docs/algorithm.md §3 (4)-(5): the relative sums
            xj, vj = inputs[f"v{j}"].pop(k)[:2]
            sx, sv, sy = sx + a * (x - xj), sv + a * (v - vj), sy + a * (y - (g1 * xj + g2 * vj))
        if LEADER and g["controller"] == "leader_follower":  # §4
            (x0,) = inputs["leader"].pop(k)
            sx, sv, sy = sx + B * (x - x0), sv + B * v, sy + B * (y - g1 * x0)
        elif g["controller"] == "leaderless":
            sy += B * y
        dz = 0.0
        for kz, zz in zip(g["K_cd_sampled"], zs, strict=True):  # the sampled K_cd, not K_cd
            dz += zz * kz
        u = -g["alpha_v"] * v + g["k_cx"] * sx + g["k_cv"] * sv + dz
        eps = sy - inputs["sensor"].pop(k)[0]  # ε = ŷ_r − y_r
        nxt = []
        for row, gu, ge in zip(g["Phi"], g["Gamma_u"], g["Gamma_eps"], strict=True):
            acc = 0.0
            for p, e in zip(row, est, strict=True):
                acc += p * e
            nxt.append(acc + gu * u + ge * eps)  # Γ_ε already holds K_o (§6 step 3)
        est = nxt
        publish("control", CONTROL.pack(TAG, VERSION, 3, ME, k, k * TS, u))  # stamped k
        publish("estimate", share(k + 1, u))  # then the share stamped k + 1
        k = state["k"] = k + 1
    if k == STEPS and not finished.is_set():
        finished.set()
        pubs["health"].put(health(final=True))  # own 5: the final health, after the last step


def health(*, final: bool) -> bytes:
    """docs/wire.md "health": k = steps run; a link's received = stamps used (own 5)."""
    k = state["k"] or 0
    gaps = sorted(b - a for a, b in itertools.pairwise(state["starts"])) or [0.0]
    rest = {"lost": 0, "late": 0, "age_p50": 0.0, "age_p99": 0.0}  # lockstep, no impairment
    links = [{"peer": j, "received": k, **rest} for j, _ in NBRS]
    msg = {"v": 1, "type": "health", "vehicle": ME, "t": k * TS, "k": k}
    msg |= {"period_p50": gaps[len(gaps) // 2], "period_p99": gaps[int(0.99 * (len(gaps) - 1))]}
    msg |= {"period_max": gaps[-1], "late_steps": 0, "missed_inputs": 0, "links": links}
    extra = {"final": int(final), "skipped_steps": 0, "first_step": 0}
    msg |= {"rejects": state["rejects"], "extra": extra | {"stale_steps": 0, "numpy_loaded": 0}}
    return bytes(msgpack.packb(msg))


def on_alive(sample: zenoh.Sample) -> None:
    key = str(sample.key_expr)
    if sample.kind == zenoh.SampleKind.PUT:
        alive.add(key)
    elif key == f"{P}/alive/launcher/0":  # the launcher went: stop too (own 6)
        state["code"] = 1
        stopped.set()


with zenoh.open(config) as session:
    block = zenoh.CongestionControl.BLOCK  # own 2: reliable, congestion control BLOCK
    pubs = {
        n: session.declare_publisher(f"{P}/vehicle/{ME}/{n}", congestion_control=block)
        for n in ("estimate", "control", "health")
    }
    subscribe(f"{P}/vehicle/{ME}/sensor", SENSOR, (TAG, VERSION, 1), "sensor")
    for j, _ in NBRS:
        subscribe(f"{P}/vehicle/{j}/estimate", ESTIMATE, (TAG, VERSION, 2, j), f"v{j}")
    if LEADER:
        subscribe(f"{P}/leader/reference", SENSOR, (TAG, VERSION, 4), "leader")
    subs += [session.declare_subscriber(f"{P}/run/{n}", on_run) for n in ("start", "stop")]
    live = session.liveliness()  # docs/wire.md "Taking part in a run", steps 2-4
    subs.append(live.declare_subscriber(f"{P}/alive/**", on_alive, history=True))
    tokens = [live.declare_token(f"{P}/alive/vehicle/{ME}")]
    peers = {f"{P}/alive/physics/0", *(f"{P}/alive/vehicle/{j}" for j, _ in NBRS)}
    peers |= {f"{P}/alive/leader/0"} if LEADER else set()
    peers |= {f"{P}/alive/dashboard/0"} if run["dashboard"] else set()
    deadline = time.monotonic() + 60.0
    while not peers <= alive and time.monotonic() < deadline:
        time.sleep(0.01)
    tokens.append(live.declare_token(f"{P}/ready/vehicle/{ME}"))
    if not (peers <= alive and started.wait(120.0)):
        sys.exit("third_party_vehicle: no peers or no start")
    with lock:
        publish("estimate", share(0, 0.0))  # own 3: the share stamped 0, before step 0
        state["k"] = 0
        advance()
    last, quiet, wait = -1, 0.0, run["lockstep_resend_s"]
    while not stopped.wait(wait):  # own 4: re-send after a quiet period, linger until stop
        with lock:
            now, again = state["k"], [(key, p) for key, d in recent.items() for p in d]
        quiet, last = (quiet + wait if now == last else 0.0), now
        if quiet >= run["lockstep_timeout_s"] and not finished.is_set():
            state["code"] = 1  # no progress for lockstep_timeout_s: a stall
            break
        for key, payload in again if quiet else ():
            pubs[key].put(payload)
    if not finished.is_set():
        pubs["health"].put(health(final=True))  # own 6: the final health on any stop
    for token in tokens:
        token.undeclare()
sys.exit(state["code"])
