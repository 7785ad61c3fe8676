# SPDX-License-Identifier: MIT
"""Write the maps of the synthetic bench vehicle (see PROVENANCE.md); run from this folder.

``python generate.py`` rewrites the three CSV files bit for bit (fixed seed).
"""

from __future__ import annotations

import csv
import math

import numpy as np

from hevopt.model.components import default_vehicle

RPM = 2.0 * math.pi / 60.0
SEED = 20261224
NOISE_REL = 0.004  # bench repeatability of a fuel-flow meter, one standard deviation


def _write(path: str, header: tuple[str, ...], rows) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for row in rows:
            writer.writerow([f"{v:.6g}" for v in row])


def main() -> None:
    rng = np.random.default_rng(SEED)
    vehicle = default_vehicle()
    engine, em = vehicle.engine, vehicle.em
    # engine: 1000-5500 rpm (the engine turns to 6000), 12-128 N m (no idle line,
    # full load not reached): 13 x 11 points, the bench's round numbers
    speeds = np.arange(1000.0, 5501.0, 375.0) * RPM
    torques = np.linspace(12.0, 128.0, 11)
    fuel = np.asarray(engine.fuel_rate_gps(speeds[:, None], torques[None, :]), dtype=float)
    fuel *= 1.0 + NOISE_REL * rng.standard_normal(fuel.shape)
    _write(
        "bench_engine_fuel.csv",
        ("speed_radps", "torque_Nm", "fuel_rate_gps"),
        [(w, t, fuel[i, j]) for i, w in enumerate(speeds) for j, t in enumerate(torques)],
    )
    _write(
        "bench_engine_max_torque.csv",
        ("speed_radps", "torque_Nm"),
        [(w, float(engine.max_torque_Nm(w))) for w in speeds],
    )
    # motor: coarser than the engine (7 x 9), 0-5000 rpm of its 6000, +-120 of its 150 N m
    em_speeds = np.linspace(0.0, 5000.0, 7) * RPM
    em_torques = np.linspace(-120.0, 120.0, 9)
    loss = np.asarray(em.loss_W(em_speeds[:, None], em_torques[None, :]), dtype=float)
    _write(
        "bench_em_loss.csv",
        ("speed_radps", "torque_Nm", "loss_W"),
        [(w, t, loss[i, j]) for i, w in enumerate(em_speeds) for j, t in enumerate(em_torques)],
    )


if __name__ == "__main__":
    main()
