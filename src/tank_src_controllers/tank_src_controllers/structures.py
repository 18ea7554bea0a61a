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

from dataclasses import dataclass
import math
from typing import Dict, Optional, Sequence, Tuple

from tank_msgs_py.contract import Structure
from tank_plant.level_observer import DISTURBANCE_NOISE_KG_MIN, NOISE_M, Observation, \
    TankObserver
from tank_plant.model import LineParams, revealed_flow_maximum

from tank_src_controllers.pi import level_pi_tuning, PIController
from tank_src_controllers.split_range import design_split_range, SplitRangeBlock

PI_OUTLET, SRC, SRC_BIAS, SRC_TRACKING = (Structure.PI_OUTLET, Structure.SRC, Structure.SRC_BIAS,
                                          Structure.SRC_TRACKING)

#: Report section 3.3, step 1: range of the internal signal v [kg/min].
V_RANGE = (-4500.0, 13500.0)
#: SIMC closed-loop time constant [min] and delay (appendix B).
TAU_C_MIN = 3.0
THETA_MIN = 0.0

INF = math.inf
#: Samples a newly active law is seeded from the applied flows (bumpless transfer).
SEED_SAMPLES = 2
#: How many of its own answers a station remembers to recognise one the plant held (the
#: plant holds the last setpoints it took while newer ones come late: tank_plant.step_gate).
#: Holds of up to 5 samples are recognised (CI saw 4 in a row late under load); a longer one
#: reads as a limit, as before. A plug that cuts a flow exactly to an answer of the last 6
#: samples is read as a hold until that answer ages out: 6 samples late at worst.
HELD_MEMORY_SAMPLES = 6
#: Flows closer than this are taken as equal when deciding which MV acts [kg/min].
FLOW_TOLERANCE_KG_MIN = 1e-6
#: src_tracking at a revealed (unmeasured) outlet limit asks this much more than the limit
#: [kg/min]: not delivered while the plug holds, the flow's step when it clears.
REVEAL_PROBE_KG_MIN = 100.0

#: Which level a law controls (``pv_source``): the estimate (tank_plant.level_observer) or
#: the reading itself; ``auto`` is the estimate for ``src_tracking`` (this project's
#: structure) and the reading for the report's structures, whose figures it reproduces. A
#: reading the observer rejects (lost, stuck, spike, frozen) is never used: every law then
#: controls the estimate.
PV_AUTO, PV_ESTIMATE, PV_READING = 'auto', 'estimate', 'reading'
PV_SOURCES = (PV_AUTO, PV_ESTIMATE, PV_READING)


@dataclass(frozen=True)
class StationInputs:
    """What tank ``i``'s station knows at a sample (flows in kg/min, levels in m)."""

    level_m: float
    level_setpoint_m: float
    #: Maximum of the outlet q_i (a plug lowers it).
    outlet_max: float
    #: Maximum of the inlet q_{i-1}; for tank 1 min(q_0 maximum, TPM setpoint).
    inlet_max: float
    #: Downstream station's inlet demand MV2_{i+1} this sample (inf for tank N).
    downstream_inlet_demand: float
    #: Upstream station's outlet offer last sample (inf for tank 1).
    upstream_outlet_offer: float
    #: Flows q_i and q_{i-1} delivered by the plant in the previous sample.
    applied_outlet: float
    applied_inlet: float

    def with_level(self, level_m: float) -> 'StationInputs':
        """The same inputs with another level (the estimate in place of the reading); as
        dataclasses.replace, without its per-call look at the fields (every sample)."""
        return StationInputs(**{**self.__dict__, 'level_m': level_m})

    @property
    def available_outlet(self) -> float:
        """U1: the most the outlet can get through the selectors."""
        return min(self.outlet_max, self.downstream_inlet_demand)

    @property
    def available_inlet(self) -> float:
        """U2: the most the inlet can get through the selectors (bias of section 3.4)."""
        return min(self.inlet_max, self.upstream_outlet_offer)


@dataclass(frozen=True)
class StationOutput:
    """Demands and selected setpoints of one station at one sample."""

    outlet_demand: float      # MV1_i [kg/min]
    inlet_demand: float       # MV2_i [kg/min] (q_max: no claim on the inlet)
    outlet_setpoint: float    # q_i after the min selector [kg/min]
    inlet_setpoint: float     # q_{i-1} after the min selector (the TPM q_0 for tank 1)
    outlet_offer: float       # what the downstream bias may count on [kg/min]
    v: float                  # controller output (internal signal) [kg/min]
    p_term: float
    i_term: float


def select_outlet(inputs: StationInputs, outlet_demand: float) -> float:
    """Min selector on q_i (figure 9)."""
    return min(inputs.outlet_max, outlet_demand, inputs.downstream_inlet_demand)


def select_inlet(inputs: StationInputs, inlet_demand: float) -> float:
    """Min selector on q_{i-1} as seen from tank i (the TPM selector for tank 1)."""
    return min(inputs.available_inlet, inlet_demand)


class _Law:
    """One structure's level control law for one tank (state: a PI controller)."""

    name = ''

    def __init__(self, pi: PIController):
        self.pi = pi

    def seed(self, inputs: StationInputs, last_error: float) -> None:
        """Bumpless start: output consistent with the flows actually applied."""
        self.pi.last_error = last_error
        self.pi.track(self._v_for_applied(inputs))

    def _v_for_applied(self, inputs: StationInputs) -> float:
        raise NotImplementedError

    def compute(self, inputs: StationInputs, dt_min: float, held: bool = False
                ) -> Tuple[float, float, float]:
        """(MV1, MV2, v) for this sample. ``held``: the plant delivered an older answer of
        the station over the last sample, not its last (TankStation.held)."""
        raise NotImplementedError

    def offer(self, inputs: StationInputs, mv1: float, v: float) -> float:
        """Outlet flow offered to the downstream bias update: the outlet demand."""
        return mv1

    def asked(self, outlet_setpoint: float) -> None:
        """The outlet setpoint this sample's selector sent to the valve."""

    def state(self) -> dict:
        return {'pi': self.pi.state()}

    def restore(self, state: dict) -> None:
        self.pi.restore(state['pi'])


class _PiOutletLaw(_Law):
    name = PI_OUTLET

    def _v_for_applied(self, inputs):
        return inputs.applied_outlet

    def compute(self, inputs, dt_min, held=False):
        v = self.pi.update(inputs.level_m, dt_min)
        return v, INF, v


class _SplitRangeLaw(_Law):
    """``src`` (figure 9): a PI controller's v through the split-range block; the MVs' limits
    and splits stay the design's, so a plug moves nothing until the integral winds."""

    name = SRC

    def __init__(self, pi: PIController, block: SplitRangeBlock):
        super().__init__(pi)
        self.block = block
        #: Whether MV2 claimed the inlet last sample (v past the first split).
        self._inlet_claimed = True

    def _limits(self, inputs: StationInputs):
        """(mv_max, split_max) of the block this sample; None: the design's."""
        return None, None

    def _v_for_applied(self, inputs):
        mv_max, split_max = self._limits(inputs)
        # An inlet at (or above) what is available was set by the TPM setpoint or the
        # upstream tank, not by this controller: it is MV2 at rest.
        inlet = inputs.applied_inlet
        if inlet >= inputs.available_inlet - FLOW_TOLERANCE_KG_MIN:
            inlet = INF
        return self.block.inverse((inputs.applied_outlet, inlet), mv_max, split_max)

    def seed(self, inputs, last_error):
        super().seed(inputs, last_error)
        self._inlet_claimed = True

    def compute(self, inputs, dt_min, held=False):
        mv_max, split_max = self._limits(inputs)
        v = self.pi.update(inputs.level_m, dt_min)
        mv1, mv2 = self.block.outputs(v, mv_max, split_max)
        return mv1, self._claim(v, mv2, split_max), v

    def _claim(self, v: float, mv2: float, split_max) -> float:
        """MV2 as a claim on the inlet: inf (none) while v rests below the first split."""
        self._inlet_claimed = v > self.block.segment_starts(split_max)[1]
        if not self._inlet_claimed:
            # MV2 at rest claims nothing: a resting MV2 equals the bias, one sample old, and
            # as a selector input it would cap the upstream outlet at last sample's flow.
            return INF
        return mv2

    def state(self) -> dict:
        return dict(super().state(), inlet_claimed=self._inlet_claimed)

    def restore(self, state: dict) -> None:
        super().restore(state)
        self._inlet_claimed = bool(state['inlet_claimed'])


class _SrcBiasLaw(_SplitRangeLaw):
    """``src_bias`` (section 3.4): as ``src``, with MV2's maximum at the available inlet."""

    name = SRC_BIAS

    def _limits(self, inputs):
        return (self.block.design.mv_max[0], inputs.available_inlet), None


class _SrcTrackingLaw(_SplitRangeLaw):
    """``src_tracking`` (this project's): the limits move both the MVs' maxima and the splits,
    v tracks the applied, selected MVs (external reset feedback), and the valve feedback
    reveals the limits nobody announced (docs/structures.md §7)."""

    name = SRC_TRACKING

    def __init__(self, pi: PIController, block: SplitRangeBlock):
        super().__init__(pi, block)
        #: The (mv_max, split_max) the applied flows were produced under.
        self._applied_limits = (None, None)
        #: The outlet setpoint asked last sample (None: none since seeding).
        self._asked_outlet: Optional[float] = None
        #: The outlet limit revealed so far (inf: none), see _reveal_outlet.
        self._revealed_outlet = INF
        #: The inlet claimed last sample, min(inlet maximum, MV2) [kg/min] (None: no claim,
        #: or none since seeding).
        self._claimed_inlet: Optional[float] = None

    def _reveal_outlet(self, inputs: StationInputs) -> float:
        """The outlet limit after last sample's feedback [kg/min] (inf: none).

        An outlet delivered below its setpoint reveals a limit at the delivered flow
        (tank_plant.model.revealed_flow_maximum). One delivered as asked shows none if it
        was asked at or above the limit revealed before (the limit is gone); asked below
        that limit it shows nothing either way, so the limit is kept. (Forgetting it there
        made the upstream tank of an unmeasured plug offer its inlet again as soon as the
        downstream claim fell below the plug: moving_bottleneck's limit cycle.)
        """
        asked = self._asked_outlet
        revealed = revealed_flow_maximum(asked, inputs.applied_outlet, FLOW_TOLERANCE_KG_MIN)
        if (revealed == INF and asked is not None
                and asked < self._revealed_outlet - FLOW_TOLERANCE_KG_MIN):
            return self._revealed_outlet
        return revealed

    def _inlet_set_upstream(self, inputs: StationInputs) -> bool:
        """Whether last sample's claimed inlet was cut by a limit the station was not told.

        The inlet flow is ``min(q_{i-1}^max, MV1_{i-1}, MV2_i)``; ``MV1_{i-1}`` is in the
        upstream's offer of that sample (this sample's input). An inlet delivered below both
        the claim and that offer reveals an inlet limit upstream (an unmeasured plug): the
        inlet was set there, not by this controller's v.
        """
        claimed = self._claimed_inlet
        return claimed is not None and inputs.applied_inlet < (
            min(claimed, inputs.upstream_outlet_offer) - FLOW_TOLERANCE_KG_MIN)

    def _outlet_cut_by_a_limit_told_late(self, inputs: StationInputs) -> bool:
        """Whether last sample's outlet was cut by a limit the station is told of only now.

        A measured plug whose conditions come a sample after the plant felt it (the
        supervisor past its deadline at the plug's sample: rule 4 of
        tank_src_controllers.protocol keeps the conditions in force) delivers the outlet
        below its setpoint, at the maximum now known. The limit set that flow, not the
        controller's v: tracking it would read the plug as a level move and answer with
        feedback alone (the unmeasured response, tens of samples); the known limit then
        moves the MVs through the new split, as on time, one sample later.
        """
        asked, applied_max = self._asked_outlet, self._applied_limits[0]
        if asked is None or applied_max is None:
            return False
        known = inputs.available_outlet
        return (known < applied_max[0] - FLOW_TOLERANCE_KG_MIN
                and inputs.applied_outlet < asked - FLOW_TOLERANCE_KG_MIN
                and abs(inputs.applied_outlet - known) <= FLOW_TOLERANCE_KG_MIN)

    def _limits(self, inputs):
        available = (min(inputs.available_outlet, self._revealed_outlet),
                     inputs.available_inlet)
        return available, available

    def asked(self, outlet_setpoint: float) -> None:
        self._asked_outlet = outlet_setpoint

    def seed(self, inputs, last_error):
        # A limit remembered from before the seeding (another law drove) says nothing now.
        self._revealed_outlet = INF
        self._revealed_outlet = self._reveal_outlet(inputs)
        super().seed(inputs, last_error)
        self._applied_limits = self._limits(inputs)
        self._asked_outlet = None
        self._revealed_outlet = INF
        self._claimed_inlet = None

    def compute(self, inputs, dt_min, held=False):
        # A held answer (the plant kept an older one: the last came late) is neither a level
        # move nor a plug: the valves did not do what v asked, and v stays as it was, with
        # the limits revealed so far. (Tracked, or read as a limit, a hold after a plug
        # wound the MVs against each other and left the TPM at its old flow for good.)
        if not held:
            self._revealed_outlet = self._reveal_outlet(inputs)
        mv_max, split_max = self._limits(inputs)
        # Back-calculate with the limits the applied flows were produced under: a change
        # of limits then moves the MVs through the new split, not the controller's v.
        # An inlet we did not claim, or one cut upstream below our claim by a limit we
        # were not told (an unmeasured plug), was set there, not by us: it says nothing
        # about our v (read it as MV2 at rest). One above our claim was the upstream's
        # held answer: as claimed.
        # An outlet cut by a limit told a sample late was set by that limit: as asked.
        applied_max, applied_split = self._applied_limits
        applied_inlet = (inputs.applied_inlet if self._inlet_claimed
                         and not self._inlet_set_upstream(inputs) else INF)
        if (self._claimed_inlet is not None
                and applied_inlet > self._claimed_inlet + FLOW_TOLERANCE_KG_MIN):
            applied_inlet = self._claimed_inlet
        applied_outlet = (self._asked_outlet if self._outlet_cut_by_a_limit_told_late(inputs)
                          else inputs.applied_outlet)
        if not held:
            self.pi.track(self.block.inverse((applied_outlet, applied_inlet),
                                             applied_max, applied_split))
        starts = self.block.segment_starts(split_max)
        self.pi.output_limits = (starts[0], starts[-1])
        self._applied_limits = (mv_max, split_max)
        v = self.pi.update(inputs.level_m, dt_min)
        mv1, mv2 = self.block.outputs(v, mv_max, split_max)
        if (mv_max[0] < inputs.available_outlet
                and mv1 >= mv_max[0] - FLOW_TOLERANCE_KG_MIN):
            # At the revealed limit: ask a probe above it, so that the feedback keeps showing
            # the plug while it lasts (delivered below the setpoint) and shows at once when
            # it clears (delivered as asked), with a flow step of the probe at most.
            mv1 = min(inputs.outlet_max, mv_max[0] + REVEAL_PROBE_KG_MIN)
        mv2 = self._claim(v, mv2, split_max)
        self._claimed_inlet = min(inputs.inlet_max, mv2) if self._inlet_claimed else None
        return mv1, mv2, v

    def state(self) -> dict:
        return dict(super().state(), applied_limits=self._applied_limits,
                    asked_outlet=self._asked_outlet,
                    revealed_outlet=(None if self._revealed_outlet == INF
                                     else self._revealed_outlet),
                    claimed_inlet=self._claimed_inlet)

    def restore(self, state: dict) -> None:
        super().restore(state)
        self._applied_limits = tuple(None if x is None else tuple(x)
                                     for x in state['applied_limits'])
        self._asked_outlet = state.get('asked_outlet')
        revealed = state.get('revealed_outlet')
        self._revealed_outlet = INF if revealed is None else float(revealed)
        self._claimed_inlet = state.get('claimed_inlet')

    def offer(self, inputs, mv1, v):
        _, split_max = self._limits(inputs)
        if v >= self.block.segment_starts(split_max)[1]:
            # What it can pass on: its outlet's limit (known or revealed) and its inlet.
            return min(inputs.outlet_max, self._revealed_outlet, inputs.available_inlet)
        return mv1


#: The law class of each split-range structure.
SPLIT_RANGE_LAWS = {SRC: _SplitRangeLaw, SRC_BIAS: _SrcBiasLaw, SRC_TRACKING: _SrcTrackingLaw}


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
        self.laws: Dict[str, _Law] = {
            PI_OUTLET: _PiOutletLaw(PIController(self.kc, self.tau_i_min, setpoint, q_bounds)),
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
        #: for tank 1 (it sets q_0 too), (outlet,) for the others.
        self._answered: Tuple[Tuple[float, ...], ...] = ()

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
            if isinstance(law, _SplitRangeLaw):
                law.block = SplitRangeBlock(self.design)
        self.reseed()

    @property
    def law(self) -> _Law:
        return self.laws[self.active]

    def switch(self, structure: str) -> None:
        """Make ``structure`` active; it is seeded from the applied flows at its next step."""
        structure = Structure.parse(structure, src_only=True)
        if structure != self.active:
            self.active = structure
            self._seed_samples = SEED_SAMPLES

    def reseed(self) -> None:
        """Seed the active law from the applied flows at the next step (after the MPC)."""
        self._seed_samples = SEED_SAMPLES

    def _own_flows(self, inputs: 'StationInputs') -> Tuple[float, ...]:
        """The delivered flows this station sets, as in ``_answered``."""
        if self.tank == 1:
            return (inputs.applied_outlet, inputs.applied_inlet)
        return (inputs.applied_outlet,)

    def held(self, inputs: 'StationInputs') -> bool:
        """Whether the plant delivered an older answer of this station over the last sample
        instead of the last one (that one came late: the plant held its setpoints).

        The signature is exact: every own flow delivered as one earlier answer set it and not
        as the last answer did. A flow cut below its setpoint by a limit is not delivered as
        any answer, so a plug is never taken for a hold.
        """
        if len(self._answered) < 2:
            return False
        delivered = self._own_flows(inputs)

        def as_answered(answer):
            return all(abs(d - a) <= FLOW_TOLERANCE_KG_MIN for d, a in zip(delivered, answer))
        return (not as_answered(self._answered[-1])
                and any(as_answered(a) for a in self._answered[:-1]))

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
        self._answered = tuple(tuple(float(x) for x in a) for a in state.get('answered', ()))

    def step(self, inputs: StationInputs, dt_min: float, continuing: bool = True
             ) -> StationOutput:
        """One sample of the active law: demands, selected setpoints, telemetry.

        ``inputs.level_m`` is the reading (NaN: lost); the law controls the reading or the
        observer's estimate (:meth:`uses_estimate`; the estimate whenever the reading is
        rejected); ``continuing`` as in :meth:`observe`.
        """
        seen = self.observe(inputs, continuing)
        if not seen.trusted or self.uses_estimate():
            inputs = inputs.with_level(seen.level_m)
        if not continuing:
            self._answered = ()
        held = self.held(inputs)
        law = self.law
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
        mv2 = min(mv2, self.q_max)
        p_term, i_term = law.pi.components
        out = StationOutput(mv1, mv2, select_outlet(inputs, mv1), select_inlet(inputs, mv2),
                            law.offer(inputs, mv1, v), v, p_term, i_term)
        law.asked(out.outlet_setpoint)
        own = ((out.outlet_setpoint, out.inlet_setpoint) if self.tank == 1
               else (out.outlet_setpoint,))
        self._answered = (self._answered + (own,))[-HELD_MEMORY_SAMPLES:]
        return out


def station_inputs(tank: int, levels_m: Sequence[float], level_setpoints_m: Sequence[float],
                   flow_maxima: Sequence[float], tpm_setpoint: float,
                   applied_flows: Sequence[float], downstream_inlet_demand: float,
                   upstream_outlet_offer: float) -> StationInputs:
    """Assemble tank ``tank``'s inputs from line-wide values (q_0..q_N indexed 0..N)."""
    i = tank
    inlet_max = flow_maxima[i - 1] if i > 1 else min(flow_maxima[0], tpm_setpoint)
    return StationInputs(
        level_m=levels_m[i - 1], level_setpoint_m=level_setpoints_m[i - 1],
        outlet_max=flow_maxima[i], inlet_max=inlet_max,
        downstream_inlet_demand=downstream_inlet_demand,
        upstream_outlet_offer=upstream_outlet_offer,
        applied_outlet=applied_flows[i], applied_inlet=applied_flows[i - 1])
