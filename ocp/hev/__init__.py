# SPDX-License-Identifier: MIT
"""The HEV energy-management problem as an NLP: direct transcription, CasADi + Ipopt.

``solve(problem, relaxation=..., warm_start=...)`` transcribes the problem of
``docs/formulation.md`` from the model evaluated on CasADi symbols, relaxes the
engine on/off decision by one of :data:`RELAXATIONS`, solves with Ipopt and
replays the answer through the exact numpy model, whose figures are the ones
reported. ``transcribe`` builds one relaxation's NLP; ``heuristic_start`` is the
cold start.
"""

from hevopt.ocp.hev.driver import INERTIA_RELAXATIONS, RELAXATIONS, solve
from hevopt.ocp.hev.nlp import PRODUCT_TORQUE_REFERENCE_NM, HEVTranscription, transcribe
from hevopt.ocp.hev.start import (
    HEURISTIC_ENGINE_POWER_W,
    HEURISTIC_ENGINE_SPEED_RADPS,
    heuristic_start,
)
from hevopt.ocp.hev.symbolic_model import ENGINE_ON_MIN_TORQUE_NM, StageClasses, stage_model
from hevopt.ocp.relaxations.solves import (
    CONTINUATION_IPOPT,
    DEFAULT_EPS_SCHEDULE_NM,
    ROUNDING_THRESHOLD,
    SPEED_RELAXATION_PER_NM,
    WARM_FIXED_IPOPT,
    WARM_PRIMAL_IPOPT,
    default_speed_relaxation,
)

__all__ = [
    "CONTINUATION_IPOPT",
    "DEFAULT_EPS_SCHEDULE_NM",
    "ENGINE_ON_MIN_TORQUE_NM",
    "HEURISTIC_ENGINE_POWER_W",
    "HEURISTIC_ENGINE_SPEED_RADPS",
    "HEVTranscription",
    "INERTIA_RELAXATIONS",
    "PRODUCT_TORQUE_REFERENCE_NM",
    "RELAXATIONS",
    "ROUNDING_THRESHOLD",
    "SPEED_RELAXATION_PER_NM",
    "WARM_FIXED_IPOPT",
    "WARM_PRIMAL_IPOPT",
    "StageClasses",
    "default_speed_relaxation",
    "heuristic_start",
    "solve",
    "stage_model",
    "transcribe",
]
