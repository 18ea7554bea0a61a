r"""The report's decentralised control structures, one :class:`TankStation` per tank.

Tank ``i`` owns its outlet valve ``q_i`` (tank 1 also the inlet ``q_0``, the TPM). Each
station runs a level controller whose demands on its outlet (MV1) and inlet (MV2) are
combined by min selectors with the neighbours' demands and the limits (figure 9):

.. math::

    q_i = \min(q_i^{max},\ MV1_i,\ MV2_{i+1}), \qquad q_0 = \min(q_0^{max},\ q_{TPM}^{sp},\ MV2_1)

where a missing neighbour (no tank N+1), and an inlet demand at rest (v below the inlet's
segment), impose nothing. What a station may use, and when:

* ``MV2_{i+1}`` of the **same** sample: stations compute downstream first (N, N-1, ..., 1),
  so the selector on ``q_i`` always sees its downstream neighbour's current inlet demand;
* the upstream neighbour's outlet *offer* of the **previous** sample (it computes after us),
  used only by the bias update: its outlet demand ``MV1_{i-1}``, except for ``src_tracking``
  as explained below;
* the flows the plant actually delivered in the previous sample (tracking).

The *available* maxima of a station's MVs follow from the selectors:
``U1 = min(q_i^max, MV2_{i+1})`` (outlet) and ``U2 = min(q_{i-1}^max, offer_{i-1})`` for
``i >= 2`` or ``U2 = min(q_0^max, q_TPM^sp)`` for tank 1 (inlet).

Structures (names as in docs/design.md §2):

``pi_outlet``
    figure 7: PI on the outlet only, the TPM stays at the inlet. Under a downstream plug the
    level has no handle left and the tank overflows.
``src``
    figure 9: PI -> split-range block (figure 10) -> MV1, MV2. Anti-windup stops integration
    when v saturates in [v_min, v_max]. Windup: v must travel through MV1's unused range
    (MV1 asks for more outlet than the plug lets through) before MV2 moves, the delay the
    report criticises.
``src_bias``
    section 3.4: as ``src``, with MV2's maximum moved to ``U2`` (figure 11), so MV2 starts to
    fall as soon as v passes the split. MV1's windup remains.
``src_tracking``
    the report's future work (chapter 6): the split-range block uses the available ranges
    ``(U1, U2)`` for both its maxima and its split values (generalised split range), and the
    controller's v is reset every sample to the v that reproduces the flows actually applied
    (external reset feedback, as DCS PID blocks do with BKCAL_IN):

    .. math::

        v_{k-1} \leftarrow SR^{-1}_{k-1}(q_i^{applied},\ q_{i-1}^{applied}), \qquad
        v_k = v_{k-1} + K_c (e_k - e_{k-1}) + K_c \frac{\Delta t}{\tau_I} e_k

    clipped to ``[v_min, v_min + U1/|alpha_1| + U2/|alpha_2|]``. When the outlet is held
    below its demand (a plug, or the downstream tank took the TPM), v is at the split and the
    next error moves the inlet at once: the TPM moves upstream tank by tank within samples.

    A plug nobody announced (``measured: false``) is not in ``q_i^max``, but the valve
    feedback shows it: an outlet delivered below the setpoint asked the sample before
    reveals a limit at the delivered flow (tank_plant.model.revealed_flow_maximum). The split
    then uses ``U1 = min(q_i^max, MV2_{i+1}, q_i^{revealed})``, so v sits at the split and
    the inlet takes over at the next error, as with a known plug. While the outlet is at
    that revealed limit the station asks the valve ``REVEAL_PROBE_KG_MIN`` above it: a
    cleared plug then shows at once (the flow follows the setpoint again), with a step of
    the probe. The limit is kept while the outlet is asked below it (such a sample shows
    nothing), and an inlet delivered below both the station's claim and the upstream's
    offer was cut upstream (an unmeasured plug there): it says nothing of the station's v.

    Because ``U1`` contains the downstream inlet demand, the outlet demand of a station on
    its inlet segment is the downstream's own demand; offering *that* to the downstream bias
    would close a loop in which two stations hold each other below capacity with both levels
    at setpoint. A ``src_tracking`` station therefore offers its outlet demand while its
    outlet acts (v below the split) and ``min(q_i^max, U2)``, what it can pass on, while its
    inlet acts.

Every station keeps all four laws; the active one drives, the others are seeded from the
applied flows when they become active (bumpless switching; tracking is memoryless, so
seeding at the switch equals tracking all along). Seeding lasts two samples because the
bias of ``src_bias`` is the upstream's outlet demand of the previous sample: on the first
sample after a switch it still comes from the old law.

A retune (:meth:`TankStation.retune`, a new SIMC ``tau_c``) changes ``K_c`` and ``tau_I`` of
every law and seeds the active one from the applied flows at its next step, as a switch does:
the first move under the new tuning is its integral increment ``K_c dt/tau_I e`` from the
applied flows, with no proportional kick (with zero error the flows do not move at all). The
split-range block does not change: its slopes ``alpha = (1, -1)`` and split values follow
from the MV ranges and the ratio of the two gains, which stays -1 (eqs. 1-4).
"""
from __future__ import annotations

from collections import deque
import math
from typing import Deque, Dict, Optional, Tuple

from tank_msgs_py import records
from tank_msgs_py.contract import Structure
from tank_plant.level_observer import DISTURBANCE_NOISE_KG_MIN, NOISE_M, Observation, \
    TankObserver
from tank_plant.model import LineParams

# The laws and the station's inputs and outputs (tank_src_controllers.laws), also importable
# from here, where the station that runs them is.
from tank_src_controllers.laws import (FLOW_TOLERANCE_KG_MIN, INF, PI_OUTLET,  # noqa: F401
                                       REVEAL_PROBE_KG_MIN, select_inlet, select_outlet,
                                       SPLIT_RANGE_LAWS, SRC, SRC_BIAS, SRC_TRACKING,
                                       station_inputs, StationInputs, StationOutput,
                                       Law, PiOutletLaw, SplitRangeLaw)
from tank_src_controllers.pi import level_pi_tuning, PIController
from tank_src_controllers.split_range import design_split_range, SplitRangeBlock

#: Report section 3.3, step 1: range of the internal signal v [kg/min].
V_RANGE = (-4500.0, 13500.0)
#: SIMC closed-loop time constant [min] and delay (appendix B).
TAU_C_MIN = 3.0
THETA_MIN = 0.0

#: Samples a newly active law is seeded from the applied flows (bumpless transfer).
SEED_SAMPLES = 2
#: How many of its own answers a station remembers to recognise one the plant held (the
#: plant holds the last setpoints it took while newer ones come late: tank_plant.step_gate).
#: Holds of up to 5 samples are recognised (CI saw 4 in a row late under load); a longer one
#: reads as a limit, as before. A plug that cuts a flow exactly to an answer of the last 6
#: samples is read as a hold until that answer ages out: 6 samples late at worst.
HELD_MEMORY_SAMPLES = 6

#: Which level a law controls (``pv_source``): the estimate (tank_plant.level_observer) or
#: the reading itself; ``auto`` is the estimate for ``src_tracking`` (this project's
#: structure) and the reading for the report's structures, whose figures it reproduces. A
#: reading the observer rejects (lost, stuck, spike, frozen) is never used: every law then
#: controls the estimate.
PV_AUTO, PV_ESTIMATE, PV_READING = 'auto', 'estimate', 'reading'
PV_SOURCES = (PV_AUTO, PV_ESTIMATE, PV_READING)


class TankStation:
    """The level control of one tank: all structures' laws, one of them active."""

    def __init__(self, tank: int, params: LineParams, structure: str = SRC_BIAS,
                 level_setpoint_m: Optional[float] = None, tau_c_min: float = TAU_C_MIN,
                 area_for_tuning_m2: Optional[float] = None, pv_source: str = PV_AUTO,
                 pv_noise_m: float = NOISE_M,
                 pv_disturbance_kg_min: float = DISTURBANCE_NOISE_KG_MIN,
                 dt_min: float = 10.0 / 60.0):
        if not 1 <= tank <= params.n_tanks:
            raise ValueError(f'tank {tank} outside 1..{params.n_tanks}')
        structure = Structure.parse(structure, src_only=True)
        self.tank = tank
        self.q_max = params.q_max_kg_min
        self._tuning_area_m2 = (params.areas_m2[tank - 1] if area_for_tuning_m2 is None
                                else area_for_tuning_m2)
        self._rho = params.rho_kg_m3
        self._q_bounds = q_bounds = (params.q_min_kg_min, params.q_max_kg_min)
        self._tune(tau_c_min)
        setpoint = params.h_nominal_m if level_setpoint_m is None else level_setpoint_m
        block = SplitRangeBlock(self.design)
        v_limits = (self.design.v_min, self.design.v_max)
        self.laws: Dict[str, Law] = {
            PI_OUTLET: PiOutletLaw(PIController(self.kc, self.tau_i_min, setpoint, q_bounds)),
        }
        for name, law in SPLIT_RANGE_LAWS.items():
            self.laws[name] = law(PIController(self.design.kc, self.tau_i_min, setpoint,
                                               v_limits), block)
        self.active = structure
        self._seed_samples = SEED_SAMPLES
        self.set_pv_source(pv_source)
        #: The tank's level estimate and the verdict on its readings, from the reading and
        #: the tank's inflow and outflow (the model's area: what the station knows).
        self.observer = TankObserver(params.areas_m2[tank - 1], params.rho_kg_m3,
                                     params.heights_m[tank - 1], dt_min, params.q_max_kg_min,
                                     pv_noise_m, pv_disturbance_kg_min)
        #: The last observation (None before the first sample).
        self.observation: Optional[Observation] = None
        #: The setpoints of its own flows it answered lately, newest last: (outlet, inlet)
        #: for tank 1 (it sets q_0 too), (outlet,) for the others; the last
        #: HELD_MEMORY_SAMPLES of them (the deque drops the oldest itself).
        self._answered: Deque[Tuple[float, ...]] = deque(maxlen=HELD_MEMORY_SAMPLES)

    def set_pv_source(self, pv_source: str) -> None:
        """Which level the laws control (PV_SOURCES), from the next sample."""
        if pv_source not in PV_SOURCES:
            raise ValueError(f"pv_source '{pv_source}' is not one of {', '.join(PV_SOURCES)}")
        self.pv_source = pv_source

    def uses_estimate(self) -> bool:
        """Whether the active law controls the estimate while the reading is good."""
        if self.pv_source == PV_AUTO:
            return self.active == SRC_TRACKING
        return self.pv_source == PV_ESTIMATE

    def observe(self, inputs: 'StationInputs', continuing: bool = True) -> Observation:
        """Sample k's reading and flows into the observer (every sample, MPC ones too).

        ``continuing`` False (the sample before was not observed: a restart, a gap): the
        estimate starts anew from this reading, as the flows of the gap are not known.
        """
        if not continuing:
            self.observer.reset()
        self.observation = self.observer.update(inputs.level_m, inputs.applied_inlet,
                                                inputs.applied_outlet, inputs.level_setpoint_m)
        return self.observation

    def _tune(self, tau_c_min: float) -> None:
        """SIMC tuning (appendix B) and the split-range design for ``tau_c_min``."""
        self.tau_c_min = float(tau_c_min)
        self.kc, self.tau_i_min = level_pi_tuning(self._tuning_area_m2, self._rho, tau_c_min,
                                                  THETA_MIN)
        # Outlet first, inlet second (step 5: maximise throughput); the inlet's own controller
        # has the same gain with the opposite sign (appendix B, eqs. 46-48).
        self.design = design_split_range(V_RANGE, [self._q_bounds] * 2, [self.kc, -self.kc])

    def retune(self, tau_c_min: float) -> None:
        """New SIMC ``tau_c`` [min]: new K_c and tau_I, bumpless from the applied flows.

        Every law gets the new tuning (integrators re-seeded to keep their outputs); the
        active law is seeded from the applied flows at its next step (module docstring).
        """
        if not (math.isfinite(tau_c_min) and tau_c_min > 0):
            raise ValueError(f'tau_c_min must be finite and positive, got {tau_c_min}')
        self._tune(tau_c_min)
        for law in self.laws.values():
            law.pi.retune(self.kc if law.name == PI_OUTLET else self.design.kc, self.tau_i_min)
            if isinstance(law, SplitRangeLaw):
                law.block = SplitRangeBlock(self.design)
        self.reseed()

    @property
    def law(self) -> Law:
        return self.laws[self.active]

    def switch(self, structure: str) -> None:
        """Make ``structure`` active; it is seeded from the applied flows at its next step."""
        if structure != self.active:
            self.active = Structure.parse(structure, src_only=True)
            self._seed_samples = SEED_SAMPLES

    def reseed(self) -> None:
        """Seed the active law from the applied flows at the next step (after the MPC)."""
        self._seed_samples = SEED_SAMPLES

    def held(self, inputs: 'StationInputs') -> bool:
        """Whether the plant delivered an older answer of this station over the last sample
        instead of the last one (that one came late: the plant held its setpoints).

        The signature is exact: every own flow delivered as one earlier answer set it and not
        as the last answer did. A flow cut below its setpoint by a limit is not delivered as
        any answer, so a plug is never taken for a hold.
        """
        answered = self._answered
        if len(answered) < 2:
            return False
        outlet, tol = inputs.applied_outlet, FLOW_TOLERANCE_KG_MIN
        inlet = inputs.applied_inlet if self.tank == 1 else None
        # Newest first: the last answer delivered is no hold; an earlier one is.
        for age, answer in enumerate(reversed(answered)):
            if abs(outlet - answer[0]) <= tol and (inlet is None
                                                   or abs(inlet - answer[1]) <= tol):
                return age > 0
        return False

    def state(self) -> dict:
        """Everything that changes per sample, as plain data (JSON: a checkpoint)."""
        return {'active': str(self.active), 'seed_samples': self._seed_samples,
                'laws': {name: law.state() for name, law in self.laws.items()},
                'observer': self.observer.state(),
                'answered': [list(a) for a in self._answered]}

    def restore(self, state: dict) -> None:
        """Continue exactly from :meth:`state` of a station with the same parameters."""
        self.active = Structure.parse(state['active'], src_only=True)
        self._seed_samples = int(state['seed_samples'])
        for name, law_state in state['laws'].items():
            self.laws[name].restore(law_state)
        if state.get('observer') is not None:
            self.observer.restore(state['observer'])
        self._answered = deque((tuple(float(x) for x in a) for a in state.get('answered', ())),
                               maxlen=HELD_MEMORY_SAMPLES)

    def step(self, inputs: StationInputs, dt_min: float, continuing: bool = True
             ) -> StationOutput:
        """One sample of the active law: demands, selected setpoints, telemetry.

        ``inputs.level_m`` is the reading (NaN: lost); the law controls the reading or the
        observer's estimate (:meth:`uses_estimate`; the estimate whenever the reading is
        rejected); ``continuing`` as in :meth:`observe`.
        """
        # Every field in order (tank_msgs_py.records: no generated __new__ per sample).
        return records.from_fields(StationOutput, self.output(inputs, dt_min, continuing))

    def output(self, inputs: StationInputs, dt_min: float, continuing: bool = True
               ) -> Tuple[float, ...]:
        """:meth:`step`'s sample, its StationOutput's fields as a plain tuple, in order: for
        a caller that unpacks them at once (the station protocol), with no record around."""
        seen = self.observe(inputs, continuing)
        if not seen.trusted or self.uses_estimate():
            inputs = inputs.with_level(seen.level_m)
        if not continuing:
            self._answered.clear()
        law = self.laws[self.active]
        # Judged only for a law that reads it (Law.reads_held); the answers are kept anyway.
        held = law.reads_held and self.held(inputs)
        law.pi.setpoint = inputs.level_setpoint_m
        if self._seed_samples:
            # Seeding with the current error as the last one: the first move of the new law
            # is its integral increment only, no proportional kick. It is done on the first
            # two samples: on the first, the upstream offer still comes from the previous
            # law (the upstream computes after us); on the second it is the new law's.
            law.seed(inputs, inputs.level_setpoint_m - inputs.level_m)
            self._seed_samples -= 1
        mv1, mv2, v = law.compute(inputs, dt_min, held)
        # "No claim" goes on the wire as the line's maximum flow: finite, and as a selector
        # input it changes nothing (every flow is at most q_max).
        q_max = self.q_max   # min(mv2, q_max)
        if q_max < mv2:
            mv2 = q_max
        p_term, i_term = law.pi.components
        outlet, inlet = select_outlet(inputs, mv1), select_inlet(inputs, mv2)
        out = (mv1, mv2, outlet, inlet, law.offer(inputs, mv1, v), v, p_term, i_term)
        law.asked(outlet)
        own = (outlet, inlet) if self.tank == 1 else (outlet,)
        self._answered.append(own)
        return out
