"""MPC of the tank line (pure CasADi: Radau collocation NLP and structured QP) and the MPC node.

Pure modules (no ROS): :mod:`.collocation` (M of report eq. 15), :mod:`.problem` (the
problem both formulations solve), :mod:`.formulation` (Radau collocation NLP, IPOPT),
:mod:`.qp` (the same problem as an OCP-structured QP), :mod:`.hpipm` (HPIPM's OCP QP
solver called directly, ctypes), :mod:`.settings` and
:mod:`.controller` (:class:`LineMpc`: one interface, warm start, failure policy),
:mod:`.estimator` (Kalman filter of levels and unmeasured outflows, capacity estimate of
unmeasured plugs) and :mod:`.offset_free` (:class:`OffsetFreeMpc`: the estimator in front of
LineMpc, as the protocol and the node run it).
"""
from .controller import LineMpc, MpcResult
from .offset_free import OffsetFreeMpc
from .settings import MpcSettings

__all__ = ['LineMpc', 'MpcResult', 'MpcSettings', 'OffsetFreeMpc']
