"""µs per control update: DNN-RISE at the paper's size, RISE alone, PD; DNN-RISE vs network size.

    python bench/controller_step.py           # full (≈ 1–2 min)
    python bench/controller_step.py --quick   # fewer sizes and samples

Inputs are realistic: one 60 s figure-eight flown in closed loop on the
point-mass plant (sitl/pointmass.py) is recorded, then every
controller replays those ControlInputs on a fresh instance, timing each
update() with perf_counter_ns (the first 200 are warm-up). The machine is
shared, so each paper-size figure is REPEATS interleaved replays: p50 is the
median of the replays' p50s, p99 the p99 of all their samples. "bound" replays the
same inputs with V̄ so small that the projection acts on every step (the slow
path: exact norms recomputed each update). Scaling: depth 1..8 hidden layers ×
width 4..64, every hidden layer the same width; the backend (fused ≤ 1200
weights, generic above) is printed with each size. Target at the paper's size:
p50 ≤ 30 µs. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

from controller import ControlInput, PositionController
from controller.trajectories import Figure8
from sitl import pointmass as plant

WARMUP = 200
REPEATS = 5


def record_inputs() -> list[ControlInput]:
    cfg = plant.make_config()
    ctrl = PositionController.from_config(cfg, "dnn-rise")
    recorded: list[ControlInput] = []
    update = ctrl.update

    def spy(inp: ControlInput):
        recorded.append(inp)
        return update(inp)

    ctrl.update = spy  # type: ignore[method-assign]
    plant.run(ctrl, "figure8", plant.PlantScenario(seed=0), cfg)
    return recorded


def time_updates(ctrl: PositionController, inputs: list[ControlInput]) -> np.ndarray:
    pc = time.perf_counter_ns
    upd = ctrl.update
    ctrl.engage()
    out = np.empty(len(inputs))
    for n, inp in enumerate(inputs):
        t0 = pc()
        upd(inp)
        out[n] = pc() - t0
    return out[WARMUP:] / 1000.0


def pcts(us: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(us, 50)), float(np.percentile(us, 99))


def sized_config(depth: int, width: int, bound_sq: float | None = None):
    cfg = plant.make_config()
    c = cfg.controller
    upd = {"hidden_sizes": (width,) * depth, "gamma": (c.gamma_per_layer()[0],) * (depth + 1)}
    if bound_sq is not None:
        upd["weight_bound_sq"] = bound_sq
    dnn = c.dnn.model_copy(update=upd)
    return cfg.model_copy(update={"controller": c.model_copy(update={"dnn": dnn})})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    args = ap.parse_args()
    if args.quick:
        args.repeats = min(args.repeats, 2)
    inputs = record_inputs()
    print(f"# controller_step: {len(inputs)} recorded closed-loop inputs (figure-eight, 100 Hz, 60 s)")
    res: dict = {"bench": "controller_step"}

    cfg = plant.make_config()

    def paper_size(kind: str) -> PositionController:
        return PositionController.from_config(cfg, kind)

    def at_bound() -> PositionController:
        return PositionController.from_config(sized_config(3, 4, bound_sq=0.05), "dnn-rise")

    def generic() -> PositionController:
        ctrl = PositionController.from_config(cfg, "dnn-rise")
        d = ctrl.law.dnn
        ctrl.law.dnn = type(d)(d.sizes, d.gammas, d.bound_sq, d.epsilon, d.weights(), backend="generic")
        return ctrl

    cases = {
        "dnn_rise": ("dnn-rise (paper size, fused)", lambda: paper_size("dnn-rise")),
        "rise": ("rise", lambda: paper_size("rise")),
        "pd": ("pd", lambda: paper_size("pd")),
        "dnn_rise_bound": ("dnn-rise, projection active every step", at_bound),
        "dnn_rise_generic": ("dnn-rise (paper size, generic backend)", generic),
    }
    samples: dict[str, list[np.ndarray]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for key, (_, make) in cases.items():
            samples[key].append(time_updates(make(), inputs))
    print(f"| controller | p50 µs (median of {args.repeats}) | p50 range | p99 µs |")
    print("| --- | --- | --- | --- |")
    for key, (label, _) in cases.items():
        p50s = [float(np.percentile(x, 50)) for x in samples[key]]
        p50 = float(np.median(p50s))
        p99 = float(np.percentile(np.concatenate(samples[key]), 99))
        res[f"{key}_p50_us"], res[f"{key}_p99_us"] = round(p50, 2), round(p99, 2)
        print(f"| {label} | {p50:.1f} | {min(p50s):.1f}–{max(p50s):.1f} | {p99:.1f} |")

    # what a node pays besides update(): the reference and the status record
    tr = Figure8()
    n = 20000
    t0 = time.perf_counter_ns()
    for i in range(n):
        tr.sample(0.01 * i)
    res["reference_sample_us"] = round((time.perf_counter_ns() - t0) / n / 1000.0, 2)
    ctrl = PositionController.from_config(cfg, "dnn-rise")
    time_updates(ctrl, inputs[:500])
    t0 = time.perf_counter_ns()
    for _ in range(n):
        ctrl.status()
    res["status_us"] = round((time.perf_counter_ns() - t0) / n / 1000.0, 2)
    print(f"reference.sample(): {res['reference_sample_us']} µs, status(): {res['status_us']} µs")

    depths = (1, 2, 3, 4, 5, 6, 7, 8)
    widths = (4, 8, 16, 32, 64)
    if args.quick:
        depths, widths = (1, 3, 8), (4, 16, 64)
    print()
    print("DNN-RISE p50 µs per update (median of 3 replays) by hidden depth (rows) × width (columns);")
    print("* = generic backend (more than 1200 weights)")
    print("| depth | " + " | ".join(f"w={w}" for w in widths) + " |")
    print("|" + " --- |" * (len(widths) + 1))
    scaling = {}
    for d in depths:
        row = []
        for w in widths:
            c = sized_config(d, w)
            probe = PositionController.from_config(c, "dnn-rise")
            n_weights = sum((a + 1) * b for a, b in zip(probe.law.dnn.sizes, probe.law.dnn.sizes[1:]))
            m = len(inputs) if n_weights < 2000 else (1200 if n_weights < 10000 else 600)
            if args.quick:
                m = min(m, 1200)
            # median over 3 fresh replays: one replay can land on a busy moment of a shared machine
            p50 = float(np.median([pcts(time_updates(PositionController.from_config(c, "dnn-rise"), inputs[:m]))[0]
                                   for _ in range(3)]))
            scaling[f"d{d}_w{w}"] = round(p50, 1)
            row.append(f"{p50:.1f}{'*' if probe.law.dnn.backend == 'generic' else ''}")
        print(f"| {d} | " + " | ".join(row) + " |")
    res["scaling_p50_us"] = scaling
    res["target_p50_us"] = 30.0
    res["meets_target"] = res["dnn_rise_p50_us"] <= 30.0
    print()
    print(json.dumps(res))


if __name__ == "__main__":
    main()
