"""The paper's parameter sets of the killifish model (data README; paper Sec. V).

:class:`~vertexpulse.tracking.replay.ReplayParameters` defaults to the final set; these are the
sets by name, as the paper and the authors' code give them.
"""

from __future__ import annotations

from dataclasses import replace

from vertexpulse.tracking.replay import ReplayParameters

__all__ = ["PAPER_PARAMETERS", "AUTHORS_CODE_PARAMETERS", "PAPER_FIRST_STAGE"]

#: The paper's final parameters (data README).
PAPER_PARAMETERS = ReplayParameters()
#: The parameters of the authors' published code (``MainFile.py`` of
#: FernandaPerezV/Annual-Killifish-Interface): the paper's final set but m_A = 0.051 /h.
AUTHORS_CODE_PARAMETERS = replace(PAPER_PARAMETERS, m_A=0.051)
#: The paper's first-stage global fit (data README).
PAPER_FIRST_STAGE = ReplayParameters(K_A_l0sq=5.75, K_P=5.16, nu_A=0.72, nu_P=1.14, m_A=0.05,
                                     m_P=0.01)
