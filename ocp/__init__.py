# SPDX-License-Identifier: MIT
"""Optimal control by direct transcription: the model as an NLP, solved by Ipopt via CasADi.

``hevopt.ocp.generic`` transcribes any :class:`~hevopt.problem.Problem` (the
problem the DP engine grids) by multiple shooting, one interval per stage;
``hevopt.ocp.hev`` poses the HEV energy-management problem from the model on
CasADi symbols and solves it by a relaxation of the engine on/off decision from
``hevopt.ocp.relaxations``.
"""
