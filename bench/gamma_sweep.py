"""Γ sweep of DNN-RISE on the point-mass plant: Γ × control rate × weight init × seeds.

    python bench/gamma_sweep.py            # full sweep (≈ 10 min on 2 cores)
    python bench/gamma_sweep.py --quick    # a smaller grid for a smoke run

The plant and scenario are sitl/pointmass.py's (the same the
closed-loop tests fly): 4.85 kg point mass, the vehicle's drag, a bounded
smooth disturbance, the arms' CoM reaction, 15 ms latency, mocap noise; the
paper's figure-eight and spiral, 60 s, errors over [10, 50] s. Seed s sets
both the scenario's noise/disturbance and the DNN's initial weights.

A run is *ok* when it stays finite, does not diverge, and its max error on
every axis is at most OK_RATIO × RISE-alone's (f̂_d ≡ 0, same seed, rate and
trajectory). OK_RATIO = 2 sits above the metric's own noise floor: at Γ = 100,
where f̂_d stays below 4 mN rms, the per-axis max-error ratio spreads over 0.62–1.50,
because RISE's sgn(e_2) on noisy measurements makes mm-level errors depend
chaotically on tiny perturbations; unstable runs show ratios of 20–240.
A Γ is *stable* at a (rate, init) cell when every seed × trajectory is ok.
The default Γ is the largest grid value that is stable in every cell *and*
whose next grid value up is also stable everywhere (one grid step, ≈ 3×, of
margin). Prints markdown tables (docs/controller.md) and, last, one JSON line.
``--load FILE`` re-analyses the runs a previous ``--out FILE`` saved.

``--variants`` instead flies DNN-RISE (default Γ), RISE alone and PD on
variants of the test scenario (seed 0), to show what the ≥ 30 % claim of the
closed-loop test rests on: the scenario as tested, without the disturbance
bias, without any disturbance force, and without noise and latency.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from multiprocessing import Pool
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

from controller import PositionController
from sitl import pointmass as plant

GAMMAS = (1e2, 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6, 2e6)
RATES_HZ = (100.0, 200.0, 500.0)
INIT_STDS = (0.1, 0.5, 1.0)
SEEDS = (0, 1, 2, 3, 4)
TRAJS = ("figure8", "spiral")
OK_RATIO = 2.0


def _run(job: tuple) -> dict:
    kind, gamma, rate, init_std, seed, traj = job
    cfg = plant.make_config(gamma=gamma, init_std=init_std, init_seed=seed)
    ctrl = PositionController.from_config(cfg, kind)
    sc = plant.PlantScenario(seed=seed, control_rate_hz=rate)
    r = plant.run(ctrl, traj, sc, cfg)
    return {
        "kind": kind,
        "gamma": gamma,
        "rate": rate,
        "init_std": init_std,
        "seed": seed,
        "traj": traj,
        "max": r.max_m.tolist(),
        "mean": r.mean_m.tolist(),
        "diverged": bool(r.diverged),
        "nan": bool(r.any_nan),
        "proj_frac": r.projection_frac,
        "fd_rms": r.fd_rms_n.tolist(),
    }


VARIANTS = {
    "as tested": {},
    "no bias": {"bias_max_n": 0.0},
    "no disturbance force": {"bias_max_n": 0.0, "amp_n": 0.0},
    "no noise, no latency": {"pos_noise_m": 0.0, "vel_noise_mps": 0.0, "latency_s": 0.0},
}


def _run_variant(job: tuple) -> tuple:
    name, kind, traj = job
    cfg = plant.make_config()
    sc = dataclasses.replace(plant.PlantScenario(seed=0), **VARIANTS[name])
    r = plant.run(PositionController.from_config(cfg, kind), traj, sc, cfg)
    return job, r.max_m.tolist(), r.mean_m.tolist()


def variants(n_jobs: int) -> None:
    jobs = list(itertools.product(VARIANTS, ("dnn-rise", "rise", "pd"), TRAJS))
    with Pool(n_jobs) as pool:
        res = {job: (mx, mn) for job, mx, mn in pool.map(_run_variant, jobs, chunksize=1)}
    print("# scenario variants (seed 0, default Γ, 100 Hz): max / mean error per axis in mm, and DNN-RISE's")
    print("# reduction vs PD in % (the closed-loop test asks >= 30 on every axis, max and mean)")
    print()
    print("| scenario | trajectory | controller | max x, y, z (mm) | mean x, y, z (mm) |")
    print("| --- | --- | --- | --- | --- |")
    out = {}
    for name in VARIANTS:
        for traj in TRAJS:
            for kind in ("dnn-rise", "rise", "pd"):
                mx, mn = res[(name, kind, traj)]
                print(f"| {name} | {traj} | {kind} | " + ", ".join(f"{1000 * v:.1f}" for v in mx) + " | "
                      + ", ".join(f"{1000 * v:.1f}" for v in mn) + " |")
            (dmx, dmn), (pmx, pmn) = res[(name, "dnn-rise", traj)], res[(name, "pd", traj)]
            red = [100 * (1 - a / b) for a, b in zip(dmx + dmn, pmx + pmn)]
            out[f"{name}/{traj}"] = round(min(red), 1)
            print(f"| {name} | {traj} | reduced vs PD % | " + ", ".join(f"{v:.0f}" for v in red[:3]) + " | "
                  + ", ".join(f"{v:.0f}" for v in red[3:]) + " |")
    print()
    print(json.dumps({"bench": "gamma_sweep_variants", "min_reduction_pct": out}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="3 Γ, 100 Hz, init 0.5, 2 seeds")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=None, help="write every run as JSON here")
    ap.add_argument("--load", type=Path, default=None, help="analyse runs saved by --out instead of flying")
    ap.add_argument("--variants", action="store_true", help="three-way comparison on scenario variants")
    args = ap.parse_args()
    if args.variants:
        variants(args.jobs)
        return
    gammas, rates, inits, seeds = GAMMAS, RATES_HZ, INIT_STDS, SEEDS
    if args.quick:
        gammas, rates, inits, seeds = (1e3, 3e4, 2e6), (100.0,), (0.5,), (0, 1)
    jobs = [("rise", None, r, 0.5, s, t) for r, s, t in itertools.product(rates, seeds, TRAJS)]
    jobs += [("dnn-rise", *j) for j in itertools.product(gammas, rates, inits, seeds, TRAJS)]
    t0 = time.perf_counter()
    if args.load:
        results = json.loads(args.load.read_text())
        gammas = tuple(sorted({r["gamma"] for r in results if r["kind"] == "dnn-rise"}))
        rates = tuple(sorted({r["rate"] for r in results}))
        inits = tuple(sorted({r["init_std"] for r in results if r["kind"] == "dnn-rise"}))
        jobs = results
    else:
        with Pool(args.jobs) as pool:
            results = pool.map(_run, jobs, chunksize=1)
    wall = time.perf_counter() - t0
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))

    rise = {(r["rate"], r["seed"], r["traj"]): r for r in results if r["kind"] == "rise"}
    cells: dict = {}
    for r in results:
        if r["kind"] != "dnn-rise":
            continue
        base = rise[(r["rate"], r["seed"], r["traj"])]
        finite = not (r["diverged"] or r["nan"]) and all(np.isfinite(r["max"]))
        ratio = max(m / b for m, b in zip(r["max"], base["max"])) if finite else float("inf")
        mean_ratio = max(m / b for m, b in zip(r["mean"], base["mean"])) if finite else float("inf")
        c = cells.setdefault((r["gamma"], r["rate"], r["init_std"]), {"ok": 0, "n": 0, "worst": 0.0, "worst_mean": 0.0, "proj": 0.0})
        c["n"] += 1
        c["ok"] += int(finite and ratio <= OK_RATIO)
        c["worst"] = max(c["worst"], ratio)
        c["worst_mean"] = max(c["worst_mean"], mean_ratio)
        c["proj"] = max(c["proj"], r["proj_frac"])

    stable = {g: all(cells[(g, r, i)]["ok"] == cells[(g, r, i)]["n"] for r in rates for i in inits) for g in gammas}
    default = None
    for a, b in itertools.pairwise(gammas):
        if stable[a] and stable[b]:
            default = a
    if args.load:
        print(f"# Γ sweep: {len(jobs)} runs loaded from {args.load}")
    else:
        print(f"# Γ sweep: {len(jobs)} runs in {wall:.0f} s ({args.jobs} processes)")
    print(f"ok = finite and max error ≤ {OK_RATIO} × RISE-alone's on every axis; cells: ok runs / runs,")
    print("worst max-error ratio (DNN-RISE / RISE), worst mean-error ratio, max fraction of samples with projection active")
    print()
    header = "| Γ | " + " | ".join(f"{int(r)} Hz, init {i}" for r in rates for i in inits) + " | stable everywhere |"
    print(header)
    print("|" + " --- |" * (len(rates) * len(inits) + 2))
    for g in gammas:
        row = [f"{g:.0e}"]
        for r in rates:
            for i in inits:
                c = cells[(g, r, i)]
                w = "∞" if not np.isfinite(c["worst"]) else f"{c['worst']:.2f}"
                wm = "∞" if not np.isfinite(c["worst_mean"]) else f"{c['worst_mean']:.2f}"
                row.append(f"{c['ok']}/{c['n']}, {w}, {wm}, {c['proj']:.2f}")
        row.append("yes" if stable[g] else "no")
        print("| " + " | ".join(row) + " |")
    print()
    base_rows = [(k, v) for k, v in sorted(rise.items())]
    worst_rise = max(max(v["max"]) for _, v in base_rows)
    print(f"RISE alone (reference): worst max error over all runs {worst_rise * 1000:.1f} mm")
    print()
    print(f"What the DNN adds at {int(rates[0])} Hz: median over seeds × trajectories of the per-axis-averaged")
    print("error ratio DNN-RISE / RISE (mean error, max error) and of the largest per-axis rms of f̂_d")
    print()
    print("| Γ | " + " | ".join(f"init {i}: mean, max ratio, f̂_d rms" for i in inits) + " |")
    print("|" + " --- |" * (len(inits) + 1))
    for g in gammas:
        row = [f"{g:.0e}"]
        for i in inits:
            mr, xr, fd = [], [], []
            for r in results:
                if r["kind"] != "dnn-rise" or r["gamma"] != g or r["init_std"] != i or r["rate"] != rates[0]:
                    continue
                b = rise[(r["rate"], r["seed"], r["traj"])]
                if r["diverged"] or r["nan"] or not all(np.isfinite(r["max"])):
                    mr.append(np.inf)
                    xr.append(np.inf)
                    continue
                mr.append(float(np.mean(np.array(r["mean"]) / np.array(b["mean"]))))
                xr.append(float(np.mean(np.array(r["max"]) / np.array(b["max"]))))
                fd.append(float(np.max(r["fd_rms"])))
            fd_s = f"{1000 * np.median(fd):.1f} mN" if fd else "–"
            row.append(f"{np.median(mr):.3f}, {np.median(xr):.3f}, {fd_s}")
        print("| " + " | ".join(row) + " |")
    print()
    print(f"default Γ (largest stable with the next grid value also stable): {default}")
    print(
        json.dumps(
            {
                "bench": "gamma_sweep",
                "runs": len(jobs),
                "wall_s": round(wall, 1),
                "ok_ratio": OK_RATIO,
                "stable": {f"{g:.0e}": stable[g] for g in gammas},
                "default_gamma": default,
            }
        )
    )


if __name__ == "__main__":
    main()
