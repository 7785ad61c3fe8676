# SPDX-License-Identifier: MIT
"""hevopt: optimal energy management of CVT hybrid electric vehicles.

Subpackages
-----------
cycles       standard driving cycles and user cycles
model        the quasi-static powertrain model, written once for numpy and CasADi
dp           generic dynamic programming engine and the HEV formulations
ocp          direct-transcription NLP (CasADi + Ipopt) and the HEV NLP
comparisons  replay through the exact model, cross-validation, sweeps, reports
"""

__version__ = "0.1.0"
