"""The level control laws of one tank, one class per structure (pure, no rclpy).

What a station knows at a sample (:class:`StationInputs`), what it answers
(:class:`StationOutput`), the min selectors (figure 9), and the law of each structure:
``pi_outlet`` (figure 7), ``src`` (figure 9), ``src_bias`` (section 3.4) and
``src_tracking`` (this project's, docs/structures.md section 4.4). The station
(tank_src_controllers.structures.TankStation) holds one of each and runs the active one;
the design and the equations are in that module's docstring.

The per-sample code writes the min and max of two or three floats as conditional
expressions, in the builtins' order (``min(a, b)`` is ``b if b < a else a``: the first of
equal values, as the builtin keeps it): the same result, bit for bit, without a builtin
call, which costs several times the comparison.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence, Tuple

from tank_msgs_py import records
from tank_msgs_py.contract import Structure
from tank_plant.model import revealed_flow_maximum

from tank_src_controllers.pi import PIController
from tank_src_controllers.split_range import SplitRangeBlock

PI_OUTLET, SRC, SRC_BIAS, SRC_TRACKING = (Structure.PI_OUTLET, Structure.SRC, Structure.SRC_BIAS,
                                          Structure.SRC_TRACKING)
INF = math.inf
#: Flows closer than this are taken as equal when deciding which MV acts [kg/min].
FLOW_TOLERANCE_KG_MIN = 1e-6
#: src_tracking at a revealed (unmeasured) outlet limit asks this much more than the limit
#: [kg/min]: not delivered while the plug holds, the flow's step when it clears.
REVEAL_PROBE_KG_MIN = 100.0


class StationInputs(NamedTuple):
    """What tank ``i``'s station knows at a sample (flows in kg/min, levels in m).

    Immutable; a named tuple, as every per-sample record of the simulator's hot path (one
    is made per tank and sample)."""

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
        """The same inputs with another level (the estimate in place of the reading)."""
        return records.from_fields(StationInputs, (level_m, *self[1:]))

    @property
    def available_outlet(self) -> float:
        """U1: the most the outlet can get through the selectors."""
        cap, demand = self.outlet_max, self.downstream_inlet_demand
        return demand if demand < cap else cap

    @property
    def available_inlet(self) -> float:
        """U2: the most the inlet can get through the selectors (bias of section 3.4)."""
        cap, offer = self.inlet_max, self.upstream_outlet_offer
        return offer if offer < cap else cap


class StationOutput(NamedTuple):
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
    # min(q_max, MV1, MV2 downstream), written out (module docstring).
    q = inputs.outlet_max
    if outlet_demand < q:
        q = outlet_demand
    demand = inputs.downstream_inlet_demand
    return demand if demand < q else q


def select_inlet(inputs: StationInputs, inlet_demand: float) -> float:
    """Min selector on q_{i-1} as seen from tank i (the TPM selector for tank 1)."""
    available = inputs.available_inlet
    return inlet_demand if inlet_demand < available else available


class Law:
    """One structure's level control law for one tank (state: a PI controller)."""

    name = ''
    #: Whether :meth:`compute` reads ``held`` (the station judges it only then: src_tracking's
    #: does; the other laws' outputs do not depend on it).
    reads_held = False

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
        """Outlet flow offered to the downstream bias update: the outlet demand (called after
        :meth:`compute` of the same sample, with its inputs and results)."""
        return mv1

    def asked(self, outlet_setpoint: float) -> None:
        """The outlet setpoint this sample's selector sent to the valve."""

    def state(self) -> dict:
        return {'pi': self.pi.state()}

    def restore(self, state: dict) -> None:
        self.pi.restore(state['pi'])


class PiOutletLaw(Law):
    name = PI_OUTLET

    def _v_for_applied(self, inputs):
        return inputs.applied_outlet

    def compute(self, inputs, dt_min, held=False):
        v = self.pi.update(inputs.level_m, dt_min)
        return v, INF, v


class SplitRangeLaw(Law):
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
        return mv1, self._claim(v, mv2, self.block.segment_starts(split_max)), v

    def _claim(self, v: float, mv2: float, starts: Tuple[float, ...]) -> float:
        """MV2 as a claim on the inlet: inf (none) while v rests below the first split
        (``starts``: the block's segment starts this sample)."""
        self._inlet_claimed = v > starts[1]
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


class SrcBiasLaw(SplitRangeLaw):
    """``src_bias`` (section 3.4): as ``src``, with MV2's maximum at the available inlet."""

    name = SRC_BIAS

    def _limits(self, inputs):
        return (self.block.design.mv_max[0], inputs.available_inlet), None


class SrcTrackingLaw(SplitRangeLaw):
    """``src_tracking`` (this project's): the limits move both the MVs' maxima and the splits,
    v tracks the applied, selected MVs (external reset feedback), and the valve feedback
    reveals the limits nobody announced (docs/structures.md §7)."""

    name = SRC_TRACKING
    reads_held = True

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
        if claimed is None:
            return False
        offer = inputs.upstream_outlet_offer
        return inputs.applied_inlet < ((offer if offer < claimed else claimed)
                                       - FLOW_TOLERANCE_KG_MIN)

    def _outlet_cut_by_a_limit_told_late(self, inputs: StationInputs) -> bool:
        """Whether last sample's outlet was cut by a limit the station is told of only now.

        A measured plug whose conditions come a sample after the plant felt it (the
        supervisor past its deadline at the plug's sample: rule 4 of
        tank_src_controllers.protocol keeps the conditions in force) delivers the outlet
        below its setpoint, at the maximum now known. One that acted only inside the last
        sample (a PLC's clock runs free, docs/plant_io.md: its plug comes between two
        readings) delivers a mean over a time that spans the plug (the PLC's Delivered is
        its scan's mean), between the maximum now known and the setpoint. Either way the
        limit set that flow, not the controller's v: tracking it would read the plug as a
        level move and answer with feedback alone (the unmeasured response, tens of
        samples); the known limit then moves the MVs through the new split, as on time,
        one sample later.
        """
        asked, applied_max = self._asked_outlet, self._applied_limits[0]
        if asked is None or applied_max is None:
            return False
        known = inputs.available_outlet
        return (known < applied_max[0] - FLOW_TOLERANCE_KG_MIN
                and known - FLOW_TOLERANCE_KG_MIN <= inputs.applied_outlet
                < asked - FLOW_TOLERANCE_KG_MIN)

    def _limits(self, inputs):
        # (U1 with the revealed limit, U2): StationInputs.available_outlet and
        # available_inlet written out, as this runs several times a sample, and their min
        # too (module docstring).
        outlet, demand, revealed = (inputs.outlet_max, inputs.downstream_inlet_demand,
                                    self._revealed_outlet)
        if demand < outlet:
            outlet = demand
        if revealed < outlet:
            outlet = revealed
        inlet, offer = inputs.inlet_max, inputs.upstream_outlet_offer
        available = (outlet, offer if offer < inlet else inlet)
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
        # An inlet we did not claim says nothing about our v: MV2 at rest. One we claimed
        # but that was set upstream, cut below the claim by a limit we were not told (an
        # unmeasured plug) or above it by the upstream's held answer, is read as claimed:
        # v stays where our claim put it.
        # An outlet cut by a limit told a sample late was set by that limit: as asked.
        applied_max, applied_split = self._applied_limits
        claimed = self._claimed_inlet
        if not self._inlet_claimed:
            applied_inlet = INF
        elif claimed is not None and (self._inlet_set_upstream(inputs) or inputs.applied_inlet
                                      > claimed + FLOW_TOLERANCE_KG_MIN):
            applied_inlet = claimed
        else:
            applied_inlet = inputs.applied_inlet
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
            probe, q_max = mv_max[0] + REVEAL_PROBE_KG_MIN, inputs.outlet_max
            mv1 = probe if probe < q_max else q_max
        mv2 = self._claim(v, mv2, starts)
        inlet_max = inputs.inlet_max
        self._claimed_inlet = ((mv2 if mv2 < inlet_max else inlet_max) if self._inlet_claimed
                               else None)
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
        # After compute() of this sample (TankStation.step): the limits it computed the MVs
        # under are _applied_limits now, the same as _limits(inputs) would give again.
        _, split_max = self._applied_limits
        if v >= self.block.segment_starts(split_max)[1]:
            # What it can pass on: its outlet's limit (known or revealed) and its inlet.
            passed, revealed = inputs.outlet_max, self._revealed_outlet
            if revealed < passed:
                passed = revealed
            available = inputs.available_inlet
            return available if available < passed else passed
        return mv1


#: The law class of each split-range structure.
SPLIT_RANGE_LAWS = {SRC: SplitRangeLaw, SRC_BIAS: SrcBiasLaw, SRC_TRACKING: SrcTrackingLaw}


def station_inputs(tank: int, levels_m: Sequence[float], level_setpoints_m: Sequence[float],
                   flow_maxima: Sequence[float], tpm_setpoint: float,
                   applied_flows: Sequence[float], downstream_inlet_demand: float,
                   upstream_outlet_offer: float) -> StationInputs:
    """Assemble tank ``tank``'s inputs from line-wide values (q_0..q_N indexed 0..N)."""
    i = tank
    if i > 1:
        inlet_max = flow_maxima[i - 1]
    else:
        q0_max = flow_maxima[0]
        inlet_max = tpm_setpoint if tpm_setpoint < q0_max else q0_max
    # Every field in order (tank_msgs_py.records): one is built per tank and sample.
    return records.from_fields(StationInputs, (levels_m[i - 1], level_setpoints_m[i - 1],
                                               flow_maxima[i], inlet_max,
                                               downstream_inlet_demand, upstream_outlet_offer,
                                               applied_flows[i], applied_flows[i - 1]))
