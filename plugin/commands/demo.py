"""orthoap demo: the built-in default job, no data of the user's needed.

Simulates the classic block (4 strips × 9 photos, f = 150 mm, 1 : 31 600,
60 % / 20 % overlap, 3 µm image noise) with Ebner errors b3 = b8 = b11 = 20 µm,
adjusts it without APs and with Ebner's 12, and prints the comparison.
"""

from __future__ import annotations

import argparse

from orthoap.adjustment import adjust
from orthoap.block import with_ap_set
from orthoap.results import result_to_dict
from orthoap.simulate import SimulationSpec, simulate_block

NAME = "demo"
HELP = "run the built-in demonstration: simulated block with systematic error, adjusted without and with APs"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0)


def run(a: argparse.Namespace) -> int:
    spec = SimulationSpec(grid="5", noise_um=3.0, inject={"b3": 20.0, "b8": 20.0, "b11": 20.0}, seed=a.seed)
    sim = simulate_block(spec)
    print(
        f"simulated block: {sim.block.n_images} photos, {sim.block.n_obs} image points, "
        f"{len(sim.block.check_point)} check points; injected b3 = b8 = b11 = 20 µm, noise 3 µm"
    )
    rows = []
    for name in ("none", "ebner12"):
        d = result_to_dict(adjust(with_ap_set(sim.block, name)))
        r = d["check"]["rmse"]
        rows.append((name, d["sigma0_um"], r["x"], r["y"], r["z"], d["ts"]["all"], d["ap"]))
    print(f"{'AP set':10s} {'sigma0 µm':>10s} {'RMSE X m':>9s} {'RMSE Y m':>9s} {'RMSE Z m':>9s} {'TS':>6s}")
    for name, s0, x, y, z, ts, _ in rows:
        print(f"{name:10s} {s0:10.2f} {x:9.3f} {y:9.3f} {z:9.3f} {ts:6.2f}")
    print(
        "Ebner APs (µm): "
        + ", ".join(f"{a['name']} {a['value'] * 1000:+.1f}±{a['sigma'] * 1000:.1f}" for a in rows[1][6])
    )
    return 0
