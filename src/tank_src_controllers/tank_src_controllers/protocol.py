"""What a station computes at a sample, from what it has received (pure, no rclpy).

A :class:`StationProtocol` is fed every message a station receives (levels, applied flows,
conditions, its neighbours' demands) and :meth:`~StationProtocol.poll` says what to do:

* ``None``: wait, a part of the sample is not in yet;
* :class:`Idle`: the sample is the MPC's, the station only listens;
* :class:`StationReply`: the station's demand and flow setpoints for the sample.

The rules, the same in the node (over topics) and in :class:`~.structures.SrcLine` (in
process, which is how a lockstep run equals the in-process simulator):

1. The sample answered is the newest whose levels came in (tank_msgs_py.sync.SampleInbox):
   a station that (re)starts joins at the current sample.
2. It needs the levels and applied flows (plant) and the conditions (supervisor) of the
   sample; while an SRC structure is active, tank ``i < N`` also needs the inlet demand of
   station ``i+1`` for the **same** sample (stations answer downstream first).
3. The upstream outlet offer (bias update) is station ``i-1``'s of the **previous** sample,
   if this station computed that sample too; otherwise (first sample, back from the MPC,
   after a restart) it is the applied inlet flow, and the law is seeded from the applied
   flows (bumpless, :meth:`~.structures.TankStation.reseed`).
4. Real time only (``neighbour_timeout_s > 0``): a neighbour message that has not come
   ``neighbour_timeout_s`` of wall time after the sample's own parts did gets a substitute,
   so a dead or hung neighbour never stalls a healthy station (docs/structures.md §6):

   * no downstream inlet demand: its newest one, if at most ``DEMAND_HOLD_SAMPLES`` samples
     old (a late message, a loaded machine: the demand chain keeps working one sample
     behind), else no claim (the outlet is bounded by its maximum only);
   * no upstream offer: the applied inlet flow (what the upstream actually delivered);
   * no conditions (a lost supervisor): the conditions in force, the newest received.

   Lockstep waits (``neighbour_timeout_s = 0``): the plant's lockstep timeout names who is
   missing, and results stay deterministic.
"""
from __future__ import annotations

import math
from typing import List, NamedTuple, Optional, Sequence, Tuple, Union

from tank_msgs_py import records
from tank_msgs_py.codec import DemandMsg, stamp_key
from tank_msgs_py.contract import owned_flows, Structure
from tank_msgs_py.sync import APPLIED, CONDITIONS, Idle, LEVELS, LineInputs

from tank_plant.model import LineParams

from tank_src_controllers.structures import SRC_BIAS, station_inputs, TankStation

DOWNSTREAM, UPSTREAM = 'downstream', 'upstream'
#: How many samples old a downstream demand may be to stand in for a late one (rule 4): as
#: long as the plant holds a silent station's valves (its command_timeout_samples default).
DEMAND_HOLD_SAMPLES = 3
#: A neighbour message not in yet and not overdue: the station waits.
_WAIT = object()


class StationReply(NamedTuple):
    """What station ``tank`` publishes for sample ``t_s``."""

    t_s: float
    #: Demands and telemetry (the demand topic, read by both neighbours).
    demand: DemandMsg
    #: Flow setpoints after the min selectors: q_first, q_first+1, ... [kg/min]
    first_flow_index: int
    setpoints: Tuple[float, ...]
    #: The law was (re)seeded from the applied flows at this sample.
    seeded: bool
    #: Messages replaced by their substitutes (rule 4): DOWNSTREAM, UPSTREAM, CONDITIONS.
    substituted: Tuple[str, ...] = ()


Decision = Union[None, Idle, StationReply]


class StationProtocol(LineInputs):
    """One tank's station: its control law (TankStation) and the per-sample rules above."""

    def __init__(self, station: TankStation, n_tanks: int, dt_s: float,
                 neighbour_timeout_s: float = 0.0):
        if not 1 <= station.tank <= n_tanks:
            raise ValueError(f'tank {station.tank} outside 1..{n_tanks}')
        super().__init__(neighbour_timeout_s)
        self.station = station
        self.tank = station.tank
        self.n_tanks = n_tanks
        self.dt_s = dt_s
        self._dt_min = dt_s / 60.0
        #: Stamp key of the last sample this station computed (None: none yet).
        self._last_computed: Optional[int] = None
        #: Stamp key of the last sample the station observed (computed or listened to).
        self._last_observed: Optional[int] = None
        #: The first of the flows it sets (contract.owned_flows: q_0 and q_1 for tank 1).
        self.first_flow_index = owned_flows(self.tank, n_tanks).start

    def state(self, reply: Optional[StationReply] = None) -> dict:
        """A checkpoint: the law's state, the last sample computed and its reply."""
        saved = {'tank': self.tank, 'last_computed_key': self._last_computed,
                 'last_observed_key': self._last_observed,
                 'station': self.station.state(), 'reply': None}
        if reply is not None:
            saved['reply'] = {'t_s': reply.t_s, 'demand': list(reply.demand),
                              'first': reply.first_flow_index,
                              'setpoints': list(reply.setpoints)}
        return saved

    def restore(self, state: dict) -> Optional[StationReply]:
        """Continue from :meth:`state`; return its last reply, to publish again.

        The sample of that reply counts as answered (its messages may have been lost with
        the old process, so the node sends them again: the same values, harmless twice). A
        restart at the next sample is then exact (rule 3 sees a continuing station); a
        later one seeds from the applied flows as usual.
        """
        if state.get('tank') != self.tank:
            raise ValueError(f'a checkpoint of tank {state.get("tank")}, not {self.tank}')
        self.station.restore(state['station'])
        self._last_computed = state['last_computed_key']
        self._last_observed = state.get('last_observed_key')
        r = state.get('reply')
        if r is None:
            return None
        self.inbox.answered(r['t_s'])
        return StationReply(r['t_s'], DemandMsg(*r['demand']), int(r['first']),
                            tuple(r['setpoints']), False)

    def add_demand(self, tank: int, demand: DemandMsg) -> None:
        """A neighbour's demand message (other tanks' are ignored)."""
        if tank == self.tank + 1:
            self.inbox.add(DOWNSTREAM, demand.t_s, demand)
        elif tank == self.tank - 1:
            self.inbox.add(UPSTREAM, demand.t_s, demand)

    # --- the decision -------------------------------------------------------------------

    def poll(self, now_s: float = 0.0) -> Decision:
        """What to do at wall time ``now_s`` [s] (module docstring); a reply answers its sample.

        ``now_s`` only matters with a neighbour timeout (rule 4). Which messages make the
        sample is decided here (rules 1, 2 and 4); what the station does with them is
        :meth:`answer` (or :meth:`listen` on the MPC's samples), which the in-process line
        (:class:`SrcLine`) calls with the same messages directly.
        """
        decision = self._decide(now_s)
        if decision is not None:
            self.inbox.answered(decision.t_s)
        return decision

    def _decide(self, now_s: float) -> Decision:
        sample = self.line_sample(now_s)
        if sample is None:
            return None
        t_s, conditions, conditions_substituted = sample
        levels, applied = self.inbox.get(LEVELS, t_s), self.inbox.get(APPLIED, t_s)
        if conditions.structure == Structure.MPC:
            return self.listen(t_s, levels, conditions, applied)
        overdue = self.overdue(now_s)
        substituted = [CONDITIONS] if conditions_substituted else []
        downstream = upstream = None
        if self.tank < self.n_tanks:
            downstream = self._neighbour(DOWNSTREAM, t_s, overdue, substituted)
            if downstream is _WAIT:
                return None
        previous_t = t_s - self.dt_s
        if self.tank > 1 and self._last_computed == stamp_key(previous_t):
            upstream = self._neighbour(UPSTREAM, previous_t, overdue, substituted)
            if upstream is _WAIT:
                return None
        return self.answer(t_s, levels, conditions, applied, downstream, upstream,
                           tuple(substituted))

    def listen(self, t_s: float, levels_m: Sequence[float], conditions,
               applied_flows: Sequence[float]) -> Idle:
        """The MPC's sample: only listen, but keep the tank's estimate current."""
        self.station.observe(self._inputs(levels_m, conditions, applied_flows, math.inf,
                                          math.inf),
                             self._observing(stamp_key(t_s), stamp_key(t_s - self.dt_s)))
        return Idle(t_s)

    def answer(self, t_s: float, levels_m: Sequence[float], conditions,
               applied_flows: Sequence[float], downstream: Optional[DemandMsg],
               upstream: Optional[DemandMsg], substituted: Tuple[str, ...] = ()
               ) -> StationReply:
        """The station's reply to SRC sample ``t_s`` (rules 2 and 3).

        ``downstream`` is station ``i+1``'s demand of this sample (None: none, no claim on
        the outlet), ``upstream`` station ``i-1``'s of the previous sample (None: none). The
        upstream offer is taken only if this station computed the previous sample too,
        else the law is seeded from the applied flows and the offer is the applied inlet.
        """
        demand, setpoints, seeded = self._answer(t_s, stamp_key(t_s), stamp_key(t_s - self.dt_s),
                                                 levels_m, conditions, applied_flows,
                                                 downstream, upstream)
        # Every field in order (tank_msgs_py.records: no generated __new__ per sample).
        return records.from_fields(StationReply, (t_s, demand, self.first_flow_index, setpoints,
                                                  seeded, substituted))

    def _answer(self, t_s: float, key: int, previous: int, levels_m: Sequence[float],
                conditions, applied_flows: Sequence[float], downstream: Optional[DemandMsg],
                upstream: Optional[DemandMsg]) -> Tuple[DemandMsg, Tuple[float, ...], bool]:
        """:meth:`answer`'s work: (demand, setpoints, seeded) of its reply, with the stamp
        keys of ``t_s`` and of the sample before it given (``key``, ``previous``).

        The in-process line (:class:`SrcLine`) calls it directly: it makes the keys once per
        sample for all its stations, which share the sample time, and needs only the demand
        and the setpoints, not the reply around them.
        """
        tank = self.tank
        continuing = self._last_computed == previous
        downstream_demand = math.inf if downstream is None else downstream.inlet_demand
        if tank == 1:
            offer = math.inf
        elif continuing and upstream is not None:
            offer = upstream.outlet_offer
        else:
            offer = applied_flows[tank - 1]
        station = self.station
        if not continuing:
            station.reseed()
        if conditions.structure != station.active:
            station.switch(conditions.structure)
        inputs = station_inputs(tank, levels_m, conditions.level_setpoints,
                                conditions.flow_maxima, conditions.tpm_setpoint, applied_flows,
                                downstream_demand, offer)
        # TankStation.step's StationOutput fields, as the plain tuple it is made of.
        (outlet_demand, inlet_demand, outlet_setpoint, inlet_setpoint, outlet_offer, v, p_term,
         i_term) = station.output(inputs, self._dt_min, self._observing(key, previous))
        self._last_computed = key
        # Every field in order (tank_msgs_py.records: no generated __new__ per sample).
        demand = records.from_fields(DemandMsg, (t_s, outlet_demand, inlet_demand, outlet_offer,
                                                 v, p_term, i_term))
        setpoints = (inlet_setpoint, outlet_setpoint) if tank == 1 else (outlet_setpoint,)
        return demand, setpoints, not continuing

    def _neighbour(self, part: str, t_s: float, overdue: bool, substituted: List[str]):
        """A neighbour's message of ``t_s``; None past the deadline (its substitute); _WAIT."""
        message = self.inbox.get(part, t_s)
        if message is not None:
            return message
        if overdue:
            substituted.append(part)
            if part == DOWNSTREAM:
                held = self.inbox.latest(part, t_s)
                if held is not None and held.t_s >= t_s - DEMAND_HOLD_SAMPLES * self.dt_s - 1e-6:
                    return held
            return None
        return _WAIT

    def _observing(self, key: int, previous: int) -> bool:
        """Whether the station observed the sample before (stamp key ``previous``) the one it
        observes now (``key``); else, after a restart or a gap, the estimate starts anew
        from this sample's reading."""
        continuing = self._last_observed == previous
        self._last_observed = key
        return continuing

    def _inputs(self, levels_m, conditions, applied, downstream_demand, offer):
        return station_inputs(self.tank, levels_m, conditions.level_setpoints,
                              conditions.flow_maxima, conditions.tpm_setpoint, applied,
                              downstream_demand, offer)


class SrcLine:
    """All stations of the line in one process, wired as the nodes are over topics.

    Each :meth:`step` gives every station the sample's levels, applied flows and conditions
    and lets stations N..1 answer in turn (StationProtocol.answer): station ``i`` gets
    station ``i+1``'s demand of this sample and station ``i-1``'s of the previous one,
    exactly what the distributed stations receive (their inboxes hold nothing else in
    lockstep), so no message passes through an inbox here.
    """

    def __init__(self, params: LineParams, dt_s: float, structure: str = SRC_BIAS,
                 **station_kwargs):
        self.params = params
        self.dt_s = dt_s
        station_kwargs.setdefault('dt_min', dt_s / 60.0)
        self.protocols = [StationProtocol(TankStation(i, params, structure, **station_kwargs),
                                          params.n_tanks, dt_s)
                          for i in range(1, params.n_tanks + 1)]
        #: Each station's demand of the last sample it answered (None: none yet), what its
        #: latched demand topic holds: a restored line is given them again.
        self.demands: List[Optional[DemandMsg]] = [None] * params.n_tanks

    @property
    def stations(self) -> List[TankStation]:
        return [p.station for p in self.protocols]

    def step(self, t_s: float, levels_m: Sequence[float], conditions,
             applied_flows: Sequence[float]) -> Optional[List[float]]:
        """Flow setpoints q_0..q_N for sample ``t_s``; None if the MPC drives (the stations
        only listen, as their nodes do: they keep their tanks' estimates)."""
        n = self.params.n_tanks
        protocols, demands = self.protocols, self.demands
        if conditions.structure == Structure.MPC:
            for protocol in protocols:
                protocol.listen(t_s, levels_m, conditions, applied_flows)
            demands[:] = [None] * n
            return None
        setpoints = [0.0] * (n + 1)
        downstream = None
        # The sample's stamp keys, the same for every station (one dt_s for the line).
        key, previous = stamp_key(t_s), stamp_key(t_s - self.dt_s)
        for i in range(n, 0, -1):
            protocol = protocols[i - 1]
            demand, own, _ = protocol._answer(t_s, key, previous, levels_m, conditions,
                                              applied_flows, downstream,
                                              demands[i - 2] if i > 1 else None)
            downstream = demands[i - 1] = demand
            first = protocol.first_flow_index
            setpoints[first:first + len(own)] = own
        return setpoints
