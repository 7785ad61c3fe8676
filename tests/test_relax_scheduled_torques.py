# SPDX-License-Identifier: MIT
"""One step from a relaxed HEV answer to the torques of its rounded engine schedule.

The smoothed relaxation's rounding (:func:`hevopt.ocp.relaxations.solves.rounded`)
and the convexified one's (:func:`hevopt.ocp.hev.convexified.applied_torques`)
are :func:`hevopt.ocp.relaxations.rounding.scheduled_torques`, each with the
engine torque its relaxation applies to the shaft (``T_e``; ``sigma T_e``,
computed here by hand, not by the declaration the module uses). Independent
check: the input-shaft torque ``T_e + T_m`` after rounding equals the one the
relaxed answer applied (to 1e-12 N m: one addition and one subtraction of
torques below 300 N m), and a running engine is at least at the floor.
"""

from __future__ import annotations

import numpy as np

from hevopt.ocp.hev.convexified import MULTIPLIER_KEY, applied_torques
from hevopt.ocp.relaxations.rounding import scheduled_torques
from hevopt.ocp.relaxations.solves import rounded

FLOOR_NM = 8.5


def _answer(seed=3, n=200):
    rng = np.random.default_rng(seed)
    te = rng.uniform(0.0, 150.0, n)
    te[::7] = rng.uniform(0.0, FLOOR_NM, te[::7].size)  # below the running floor
    te[::11] = 0.0
    return {
        "soc": rng.uniform(0.5, 0.7, n + 1),
        "engine_torque_Nm": te,
        "em_torque_Nm": rng.uniform(-120.0, 120.0, n),
        "ratio": rng.uniform(0.5, 2.5, n),
        MULTIPLIER_KEY: rng.uniform(0.0, 1.0, n),
    }


def _check_balance(out, applied, values, on):
    shaft = out["engine_torque_Nm"] + out["em_torque_Nm"]
    np.testing.assert_allclose(shaft, values["em_torque_Nm"] + applied, rtol=0, atol=1e-12)
    assert np.all(out["engine_torque_Nm"][on] >= FLOOR_NM)
    assert np.all(out["engine_torque_Nm"][~on] == 0.0)
    np.testing.assert_array_equal(out["engine_on"], on.astype(float))


def test_the_convexified_rounding_keeps_the_applied_shaft_torque():
    values = _answer()
    rng = np.random.default_rng(5)
    schedule = (rng.uniform(size=values["ratio"].size) > 0.5).astype(float)
    out = applied_torques(values, schedule, FLOOR_NM)
    applied = values[MULTIPLIER_KEY] * values["engine_torque_Nm"]
    _check_balance(out, applied, values, schedule > 0.5)
    reference = scheduled_torques(values, schedule > 0.5, applied, FLOOR_NM)
    for key in reference:
        np.testing.assert_allclose(out[key], reference[key], rtol=0, atol=1e-12)


def test_the_smoothed_rounding_keeps_the_engine_torque_on_the_shaft():
    values = _answer(seed=7)
    sigma = np.random.default_rng(8).uniform(size=values["ratio"].size)
    out = rounded(values, sigma, FLOOR_NM)
    on = sigma > 0.5
    _check_balance(out, values["engine_torque_Nm"], values, on)
    np.testing.assert_array_equal(out["soc"], values["soc"])
    np.testing.assert_array_equal(out["ratio"], values["ratio"])
