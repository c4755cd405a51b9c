"""Model benchmarks (foundation issue), in one run:

    .venv/bin/python bench/model_bench.py [--quick] [--repeat R] [--out PATH]

1. reference simulator: ``simulate_sampled`` on a 10,000-vehicle ring (absolute measurement
   on every 10th vehicle, constant disturbances), 60 s at T_s = 10 ms — target ≤ 10 s wall;
2. continuous time: exact LTI propagation (``closed_loop`` + ``propagate_exact``: its
   per-mode path, eigen-decompositions, Sylvester decoupling and expms included) against
   scipy ``solve_ivp`` (``propagate_ivp``, rtol 1e-10) on one 100-vehicle closed loop (ring
   with random chords, constant + sinusoid disturbances), state at t = 60 s — target ≥ 100×
   faster, max |difference| ≤ 1e-6; the dense path (one expm of the whole loop) is timed too;
3. design + certification of a 316×316 grid (99,856 vehicles, 2 % with an absolute
   measurement) — target ≤ 5 s; also a 100,000-vehicle ring (λ2 ≈ 4e-9), the sparse spectra
   checked against dense ``eigvalsh`` on 1,600–3,000-vehicle versions of both graphs and
   against the closed-form Laplacian spectra, and ``predicted_agreement`` (Lemma 1, a
   sparse solve) timed on the grid.

``--quick`` shrinks every case (a few seconds in all on a quiet machine) for the smoke
test; its targets do not apply. On a busy host run it with ``OPENBLAS_NUM_THREADS=1`` (the
test suite does): OpenBLAS's spinning threads made it 5x slower at load 10 on 2 cores.
Prints a table and writes JSON (default bench/results/model_bench.json, or
model_bench_quick.json with --quick). Wall-clock numbers depend on the machine and on what
else runs: the JSON records the machine and the load average. Targets are reported, not
asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import scipy

from rallypoint.model.agreement import predicted_agreement
from rallypoint.model.continuous import closed_loop, propagate_exact, propagate_ivp
from rallypoint.model.design import Design, design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.margins import sampled_stability
from rallypoint.model.modal import modal_form
from rallypoint.model.reference import InitialState, simulate_sampled
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import DENSE_LIMIT, Topology, grid_edges, ring_edges

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
T = TypeVar("T")


@dataclass(frozen=True)
class Sizes:
    """Problem sizes of one run (full or --quick)."""

    sim_vehicles: int
    sim_duration: float
    cont_vehicles: int
    cont_duration: float
    grid_side: int
    ring_vehicles: int
    check_grid_side: int
    check_ring_vehicles: int


FULL = Sizes(10_000, 60.0, 100, 60.0, 316, 100_000, 50, 3000)
QUICK = Sizes(1_000, 5.0, 20, 20.0, 60, 5_000, 40, 1600)

TARGETS = {
    "reference_wall_s": 10.0,
    "continuous_speedup": 100.0,
    "continuous_max_abs_diff": 1e-6,
    "design_wall_s": 5.0,
}


def _summary(walls: list[float], cpus: list[float]) -> dict[str, Any]:
    best = min(walls)
    return {
        "wall_s": best,
        "wall_s_median": statistics.median(walls),
        "walls_s": walls,
        "cpu_s": cpus[walls.index(best)],
    }


def timed_together(fns: list[Callable[[], T]], repeat: int) -> list[tuple[T, dict[str, Any]]]:
    """Run each of ``fns`` in turn, ``repeat`` rounds. The best wall time of each is its
    measurement (the least disturbed by other load; all are kept to show the spread), and
    interleaving the rounds exposes the candidates of a comparison to the same load."""
    walls: list[list[float]] = [[] for _ in fns]
    cpus: list[list[float]] = [[] for _ in fns]
    outs: list[Any] = [None] * len(fns)
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            c0, t0 = time.process_time(), time.perf_counter()
            outs[k] = fn()
            walls[k].append(time.perf_counter() - t0)
            cpus[k].append(time.process_time() - c0)
    return [(outs[k], _summary(walls[k], cpus[k])) for k in range(len(fns))]


def timed(fn: Callable[[], T], repeat: int) -> tuple[T, dict[str, Any]]:
    """``fn`` alone, best of ``repeat``."""
    return timed_together([fn], repeat)[0]


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "nproc": len(os.sched_getaffinity(0)),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "env": {
            k: os.environ[k]
            for k in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
            if k in os.environ
        },
    }
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        info["numpy_blas"] = f"{blas.get('name')} {blas.get('version')}"
    except (KeyError, TypeError):
        pass
    try:
        from threadpoolctl import threadpool_info

        info["threadpools"] = [
            {k: p.get(k) for k in ("user_api", "internal_api", "version", "num_threads")}
            for p in threadpool_info()
        ]
    except ImportError:
        pass  # not a dependency; the numpy/scipy versions identify their OpenBLAS
    return info


def loadavg() -> list[float]:
    """1/5/15-minute load averages (other work on the machine skews wall times)."""
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def random_initial(n: int, nz: int, rng: np.random.Generator) -> InitialState:
    """Positions ±20, speeds ±5, disturbance states ±3, observers at rest."""
    return InitialState(
        x=rng.uniform(-20.0, 20.0, n),
        v=rng.uniform(-5.0, 5.0, n),
        z=rng.uniform(-3.0, 3.0, (n, nz)),
        observer=np.zeros((n, 2 + nz)),
    )


def ring_with_chords(n: int, chords: int, n_abs: int, rng: np.random.Generator) -> Topology:
    """A ring plus ``chords`` random extra links; ``n_abs`` random vehicles with b_i = 1."""
    edges = set(ring_edges(n))
    while len(edges) < n + chords:
        i, j = sorted(int(a) for a in rng.choice(n, size=2, replace=False))
        edges.add((i, j))
    absolute = rng.choice(n, size=n_abs, replace=False)
    return Topology.from_edges(n, sorted(edges), [int(a) for a in absolute], one_based=False)


# --- 1. reference simulator ----------------------------------------------------------


def bench_reference(s: Sizes, repeat: int) -> dict[str, Any]:
    n, ts = s.sim_vehicles, 0.01
    # A ring rather than the 100×100 grid: with b_i = 1 on every 10th vehicle the grid's
    # sampled loop is unstable at 10 ms (largest stable T_s ≈ 9.6 ms) and would overflow.
    topo = Topology.from_edges(n, ring_edges(n), range(0, n, 10), one_based=False)
    shape = DisturbanceShape.constant()
    des, design_t = timed(lambda: design(topo, shape), 1)
    law = SampledLaw.build(des, ts)
    ini = random_initial(n, shape.nz, np.random.default_rng(1))
    sim, t = timed(
        lambda: simulate_sampled(law, topo, ini, s.sim_duration, record_every=100), repeat
    )
    tr = sim.trajectory
    return {
        "graph": f"ring {n}, b_i = 1 on every 10th vehicle",
        "vehicles": n,
        "disturbance": "constant",
        "sample_period_s": ts,
        "duration_s": s.sim_duration,
        "steps": sim.steps,
        "record_every": 100,
        **t,
        "vehicle_steps_per_s": n * sim.steps / t["wall_s"],
        "design_wall_s": design_t["wall_s"],
        "sampled_radius": sampled_stability(des, ts).radius,
        "final_spread": float(tr.spread[-1]),
        "final_max_speed": float(np.abs(tr.v[-1]).max()),
        "target_wall_s": TARGETS["reference_wall_s"],
    }


# --- 2. continuous time: exact vs solve_ivp ------------------------------------------


def _warm_up() -> None:
    """Load what the first expm / solve_ivp would otherwise import inside a timed call."""
    rng = np.random.default_rng(0)
    topo = ring_with_chords(6, 2, 2, rng)
    des = design(topo, DisturbanceShape.constant_sinusoid(0.4))
    loop = closed_loop(des, topo)
    q0 = loop.initial(random_initial(6, 3, rng))
    times = np.array([0.0, 1.0])
    propagate_exact(loop, q0, times)
    propagate_exact(dataclasses.replace(loop, parts=None), q0, times)
    propagate_ivp(loop, q0, times)


def bench_continuous(s: Sizes, repeat: int) -> dict[str, Any]:
    _warm_up()
    n, t_end = s.cont_vehicles, s.cont_duration
    rng = np.random.default_rng(2)
    topo = ring_with_chords(n, n // 5, max(1, n // 10), rng)
    shape = DisturbanceShape.constant_sinusoid(0.4)
    des = design(topo, shape)
    ini = random_initial(n, shape.nz, rng)
    loop, t_loop = timed(lambda: closed_loop(des, topo), 1)
    q0 = loop.initial(ini)
    assert loop.parts is not None
    path = "modal" if modal_form(loop.parts, loop.M, loop.m) is not None else "dense"
    # Without its parts the loop can only take the dense path (one expm of the whole loop).
    dense_loop = dataclasses.replace(loop, parts=None)
    ends = np.array([0.0, t_end])
    # The same final state also through a 1 s grid: the exponentials of 1 s (fewer
    # squarings than 60 s) applied 60 times.
    grid = np.arange(0.0, t_end + 0.5, 1.0)
    (exact, t_exact), (exact_grid, t_grid), (dense, t_dense), (ivp, t_ivp) = timed_together(
        [
            lambda: propagate_exact(loop, q0, ends),
            lambda: propagate_exact(loop, q0, grid),
            lambda: propagate_exact(dense_loop, q0, ends),
            lambda: propagate_ivp(loop, q0, ends, rtol=1e-10),
        ],
        repeat,
    )
    diff = float(np.abs(exact[-1] - ivp[-1]).max())
    plant, _ = loop.split(exact[-1])
    return {
        "graph": f"ring {n} + {n // 5} random chords, {max(1, n // 10)} with b_i = 1",
        "vehicles": n,
        "state_dim": int(q0.size),
        "disturbance": "constant_sinusoid(0.4)",
        "t_end_s": t_end,
        "closed_loop_build_s": t_loop["wall_s"],
        "exact_path": path,
        "exact": t_exact,
        "exact_1s_grid": t_grid,
        "exact_dense": t_dense,
        "ivp": {**t_ivp, "method": "DOP853", "rtol": 1e-10, "atol": 1e-12},
        "speedup": t_ivp["wall_s"] / t_exact["wall_s"],
        "speedup_1s_grid": t_ivp["wall_s"] / t_grid["wall_s"],
        "speedup_dense": t_ivp["wall_s"] / t_dense["wall_s"],
        "max_abs_diff": diff,
        "max_abs_diff_1s_grid": float(np.abs(exact_grid[-1] - ivp[-1]).max()),
        "max_abs_diff_dense": float(np.abs(dense[-1] - ivp[-1]).max()),
        "max_abs_diff_modal_vs_dense": float(np.abs(exact[-1] - dense[-1]).max()),
        "max_abs_state": float(np.abs(exact[-1]).max()),
        "final_position_spread": float(np.ptp(plant[:, 0])),
        "target_speedup": TARGETS["continuous_speedup"],
        "target_max_abs_diff": TARGETS["continuous_max_abs_diff"],
    }


# --- 3. design + certification of a large sparse graph -------------------------------


def grid_topology(side: int, seed: int) -> Topology:
    n = side * side
    absolute = np.random.default_rng(seed).choice(n, size=max(1, n // 50), replace=False)
    return Topology.from_edges(
        n, grid_edges(side, side), [int(a) for a in absolute], one_based=False
    )


def ring_topology(n: int, seed: int) -> Topology:
    absolute = np.random.default_rng(seed).choice(n, size=max(1, n // 50), replace=False)
    return Topology.from_edges(n, ring_edges(n), [int(a) for a in absolute], one_based=False)


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def exact_laplacian_extremes(kind: str, size: int) -> tuple[float, float]:
    """Closed-form (λ2, λN) of L: ring C_n and the side×side grid (P_side □ P_side)."""
    if kind == "ring":
        top = 4.0 if size % 2 == 0 else 4.0 * math.sin(math.pi * (size // 2) / size) ** 2
        return 4.0 * math.sin(math.pi / size) ** 2, top
    path2 = 4.0 * math.sin(math.pi / (2 * size)) ** 2
    pathn = 4.0 * math.sin(math.pi * (size - 1) / (2 * size)) ** 2
    return path2, 2.0 * pathn


def spectra_errors(topo: Topology, kind: str, size: int, dense: bool) -> dict[str, float]:
    """Relative errors of the sparse extremes against dense eigvalsh and the closed form."""
    assert topo.n > DENSE_LIMIT  # so that Topology.spectra takes the sparse path
    sp_ = topo.spectra()
    out: dict[str, float] = {}
    ex2, exn = exact_laplacian_extremes(kind, size)
    out["lambda2_vs_closed_form"] = _rel(sp_.lambda2, ex2)
    out["lambdaN_vs_closed_form"] = _rel(sp_.lambdaN, exn)
    if dense:
        lam = np.linalg.eigvalsh(topo.laplacian.toarray())
        mu = np.linalg.eigvalsh(topo.reduced_laplacian.toarray())
        out["lambda2_vs_dense"] = _rel(sp_.lambda2, float(lam[1]))
        out["lambdaN_vs_dense"] = _rel(sp_.lambdaN, float(lam[-1]))
        out["mu1_vs_dense"] = _rel(sp_.mu1, float(mu[0]))
        out["muN_vs_dense"] = _rel(sp_.muN, float(mu[-1]))
        out["dense_lambda2_vs_closed_form"] = _rel(float(lam[1]), ex2)
    return out


def design_case(
    make: Callable[[], Topology], kind: str, size: int, repeat: int
) -> tuple[Design, Topology, dict[str, Any]]:
    """Time design() on fresh topologies (spectra are cached per Topology)."""
    shape = DisturbanceShape.constant()
    tops = [make() for _ in range(2 * repeat)]
    spec, t_spec = timed(lambda: tops.pop().spectra(), repeat)
    holder: list[Topology] = []

    def run() -> Design:
        holder.append(tops.pop())
        return design(holder[-1], shape)

    des, t_des = timed(run, repeat)
    topo = holder[-1]
    cert = des.certification
    rec: dict[str, Any] = {
        "vehicles": topo.n,
        "edges": len(topo.edges),
        "absolute": int(sum(topo.b)),
        **t_des,
        "spectra_wall_s": t_spec["wall_s"],
        "spectra_walls_s": t_spec["walls_s"],
        "lambda2": spec.lambda2,
        "lambdaN": spec.lambdaN,
        "mu1": spec.mu1,
        "muN": spec.muN,
        "gains": {"k_cx": des.k_cx, "k_cv": des.k_cv, "K_o": des.K_o.tolist()},
        "certification": {
            "controller_max_real": cert.controller_max_real,
            "observer_max_real": cert.observer_max_real,
            "modes_checked": cert.modes_checked,
            "exhaustive": cert.exhaustive,
        },
        "errors": spectra_errors(topo, kind, size, dense=False),
    }
    return des, topo, rec


def bench_design(s: Sizes, repeat: int) -> dict[str, Any]:
    side = s.grid_side
    build_t0 = time.perf_counter()
    grid_topology(side, 3)
    build_s = time.perf_counter() - build_t0
    des, topo, grid = design_case(lambda: grid_topology(side, 3), "grid", side, repeat)
    grid["graph"] = f"grid {side}x{side}, 2 % random b_i = 1"
    grid["topology_build_s"] = build_s
    ini = random_initial(topo.n, 1, np.random.default_rng(4))
    agree, t_agree = timed(lambda: predicted_agreement(des, topo, ini), repeat)
    grid["predicted_agreement"] = {"value": agree, **t_agree}

    n_ring = s.ring_vehicles
    _, _, ring = design_case(lambda: ring_topology(n_ring, 5), "ring", n_ring, repeat)
    ring["graph"] = f"ring {n_ring}, 2 % random b_i = 1"

    cg, cr = s.check_grid_side, s.check_ring_vehicles
    validation = {
        f"grid {cg}x{cg}": spectra_errors(grid_topology(cg, 3), "grid", cg, dense=True),
        f"ring {cr}": spectra_errors(ring_topology(cr, 5), "ring", cr, dense=True),
    }
    return {
        "grid": grid,
        "ring": ring,
        "validation": validation,
        "max_rel_err_vs_dense": max(
            v
            for d in validation.values()
            for k, v in d.items()
            if k.startswith(("lambda", "mu")) and k.endswith("vs_dense")
        ),
        "max_rel_err_vs_closed_form": max(
            v
            for d in (*validation.values(), grid["errors"], ring["errors"])
            for k, v in d.items()
            if k.startswith("lambda") and k.endswith("vs_closed_form")
        ),
        "target_wall_s": TARGETS["design_wall_s"],
    }


# --- report ---------------------------------------------------------------------------


def table(res: dict[str, Any], quick: bool) -> str:
    ref, con, des = res["reference"], res["continuous"], res["design"]
    g, r = des["grid"], des["ring"]

    def met(ok: bool) -> str:
        return "(quick)" if quick else ("yes" if ok else "NO")

    rows = [
        ("benchmark", "measured", "target", "met"),
        (
            f"reference sim, {ref['vehicles']} veh, {ref['steps']} steps",
            f"{ref['wall_s']:.2f} s",
            f"<= {ref['target_wall_s']:g} s",
            met(ref["wall_s"] <= ref["target_wall_s"]),
        ),
        (
            f"continuous exact vs ivp, {con['vehicles']} veh, t={con['t_end_s']:g} s",
            f"{con['speedup']:.0f}x "
            f"({con['exact']['wall_s']:.3f} s vs {con['ivp']['wall_s']:.1f} s)",
            f">= {con['target_speedup']:g}x",
            met(con["speedup"] >= con["target_speedup"]),
        ),
        (
            f"  same, exact on a 1 s grid ({con['exact_path']} path)",
            f"{con['speedup_1s_grid']:.0f}x ({con['exact_1s_grid']['wall_s']:.3f} s)",
            "",
            "",
        ),
        (
            "  same, dense path (one expm of the whole loop)",
            f"{con['speedup_dense']:.0f}x ({con['exact_dense']['wall_s']:.2f} s)",
            "",
            "",
        ),
        (
            "  max |exact - ivp| at t_end",
            f"{con['max_abs_diff']:.1e}",
            f"<= {con['target_max_abs_diff']:g}",
            met(con["max_abs_diff"] <= con["target_max_abs_diff"]),
        ),
        (
            f"design + certification, {g['graph']}",
            f"{g['wall_s']:.2f} s (spectra {g['spectra_wall_s']:.2f} s)",
            f"<= {des['target_wall_s']:g} s",
            met(g["wall_s"] <= des["target_wall_s"]),
        ),
        (
            "  predicted_agreement (sparse solve), same graph",
            f"{g['predicted_agreement']['wall_s']:.2f} s",
            "",
            "",
        ),
        (
            f"design + certification, {r['graph']}",
            f"{r['wall_s']:.2f} s (λ2 = {r['lambda2']:.4g})",
            f"<= {des['target_wall_s']:g} s",
            met(r["wall_s"] <= des["target_wall_s"]),
        ),
        (
            "  sparse spectra, max rel err vs dense eigvalsh",
            f"{des['max_rel_err_vs_dense']:.1e}",
            "",
            "",
        ),
        (
            "  sparse λ2, λN, max rel err vs closed form",
            f"{des['max_rel_err_vs_closed_form']:.1e}",
            "",
            "",
        ),
    ]
    w = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(row)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smoke-sized run (~10 s)")
    ap.add_argument("--repeat", type=int, default=None, help="timed repeats (best is kept)")
    ap.add_argument("--out", type=Path, default=None, help="JSON path")
    args = ap.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    repeat = args.repeat or (1 if args.quick else 3)
    out = args.out or RESULTS / ("model_bench_quick.json" if args.quick else "model_bench.json")

    load0 = loadavg()
    t0 = time.perf_counter()
    res: dict[str, Any] = {}
    for name, fn in (
        ("reference", bench_reference),
        ("continuous", bench_continuous),
        ("design", bench_design),
    ):
        print(f"[model_bench] {name} ...", file=sys.stderr, flush=True)
        res[name] = fn(sizes, repeat)
    doc = {
        "benchmark": "model (foundation)",
        "command": "bench/model_bench.py" + (" --quick" if args.quick else ""),
        "quick": args.quick,
        "repeat": repeat,
        "machine": machine(),
        "loadavg_start": load0,
        "loadavg_end": loadavg(),
        "total_wall_s": time.perf_counter() - t0,
        "targets": TARGETS,
        **res,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(table(res, args.quick))
    print(f"\nload average {load0} -> {doc['loadavg_end']}; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
