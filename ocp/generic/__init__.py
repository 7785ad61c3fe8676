# SPDX-License-Identifier: MIT
"""Direct multiple-shooting transcription of any :class:`~hevopt.problem.Problem` for Ipopt.

``solve(problem)`` transcribes a problem (one shooting interval per stage, the
model as the exact discrete-time map, every margin a path constraint) and solves
it; ``transcribe(problem)`` gives the :class:`Transcription` to extend or solve
later.
"""

from hevopt.ocp.generic.nlp import SYMBOLIC_TYPES, Transcription
from hevopt.ocp.generic.shooting import STAGE_MODES, solve, transcribe
from hevopt.ocp.layout import Layout

__all__ = ["STAGE_MODES", "SYMBOLIC_TYPES", "Layout", "Transcription", "solve", "transcribe"]
