"""MPC of the tank line (pure CasADi: Radau collocation NLP and structured QP) and the MPC node.

Pure modules (no ROS): :mod:`.collocation` (M of report eq. 15), :mod:`.problem` (the
problem both formulations solve), :mod:`.formulation` (Radau collocation NLP, IPOPT),
:mod:`.qp` (the same problem as an OCP-structured QP, hpipm), :mod:`.settings` and
:mod:`.controller` (:class:`LineMpc`: one interface, warm start, failure policy).
"""
from .controller import LineMpc, MpcResult
from .settings import MpcSettings

__all__ = ['LineMpc', 'MpcResult', 'MpcSettings']
