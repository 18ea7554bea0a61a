"""Which member of a redundant pair drives the valves (pure, no rclpy).

A station (or the MPC) may run as a pair, as DCS regulatory controllers do: the *primary*
and a hot *standby*, started with ``role:=standby``. Both receive every input and compute
every sample with the same protocol, so their states (the PI integral included) are equal;
only the member that *drives* publishes. An :class:`Arbiter` decides, per member, from
what that member sees. Times are wall seconds on one clock (time.time(): DDS source
timestamps are on it; across hosts the clocks must be synchronised, e.g. NTP). A sample's
*reference* is the source time of the message that completed its inputs (the same message
reaches both members), so both measure from the same event.

Detection is the partner's missing answer at the sample (each member sees its partner's
answers on the topic it publishes to, and in real time the plant's receipts of them, so an
answer that reached the valve but not the partner still counts as given): faster than
any heartbeat (a heartbeat is lost only after contract.HEARTBEAT_MISSES periods, 0.2 s at
x60), and tied to the sample the plant is waiting for.

1. **Start.** A primary drives; a standby stands by. A member restarted from a checkpoint
   that knew its partner stands by: a returning primary comes back as standby.
2. **Takeover.** A standing-by member whose own reply to sample k is ready, and whose
   partner's answer to k has not come ``takeover_s`` after k's reference, drives from k on
   (its reply goes out at once, before the plant's tick). The window closes
   ``WINDOW_FRACTION * takeover_s`` after it opens: a member starved of CPU past it leaves
   the sample (the plant holds the setpoint). The driver publishes only within ``fence_s``
   (rule 3), so the windows [0, fence_s) and [takeover_s, 1.5 takeover_s) never overlap and
   an answer has ``takeover_s - fence_s`` to reach the other member (directly, or as the
   plant's receipt: two hops and the plant's callback). A member back from a
   gap (its previous reply was not of the previous sample: a healed partition's backlog
   holds its partner's answers, seconds late) takes over nothing for ``REJOIN_GRACE_S``
   unless commanded. Only one member stands
   by with an open window: one that stood by at sample k (rules 3, 4) takes over nothing up
   to k, one that handed the valves over by command takes over nothing by time (rule 5
   only), and a member takes over nothing in its first ``grace_s`` unless commanded (DDS
   discovery: a restarted member may not have matched its partner's answers yet).
3. **Fencing.** A driving member that knows a partner stands by, instead of publishing, a
   reply (a) whose reference is more than ``fence_s`` (< ``takeover_s``) old: the partner may
   have taken that sample; (b) that does not follow its previous reply by one sample: it
   missed samples (hung, cut off by a partition), so the partner has taken over. A member
   that stood by this way takes over again from the next sample by rule 2 if its partner
   turns out to be gone.
4. **Split brain backstop.** A driving member that sees its partner answer a sample it
   drives too stands by, unless it is the one to drive: the commanded member, else the
   configured standby.
5. **Liveness.** A standing-by member that has seen no answer of its partner to the
   last ``SILENT_SAMPLES`` sample(s) (the member that wins a tie by rule 4: the commanded one,
   else the standby role; the other one sample more, so they never take it at once) while
   it computed them takes the valves at its next reply (if that sample is current: not one
   that a restarted member catches up on, nor in its grace), whatever its windows: both members
   too slow for their windows (a cold MPC solve, a starved machine) must not leave the
   valves without a driver for good.
6. **Command (hand back).** A drive command naming a member makes it the commanded one:
   its driving partner stands by at once, and it takes over by rule 2 within ``takeover_s``.

``takeover_s = 0`` (lockstep): no takeover on time; only commands and restarts move the role.
"""
from __future__ import annotations

import math
import re
from typing import Optional, Set, Tuple

from tank_msgs_py.codec import stamp_key

PRIMARY, STANDBY = 'primary', 'standby'
ROLES = (PRIMARY, STANDBY)
#: A standby's node name is its primary's with this suffix (src_tank_2_standby, mpc_standby).
STANDBY_SUFFIX = '_standby'
#: Decisions of :meth:`Arbiter.reply`.
PUBLISH, SILENT, WAIT = 'publish', 'silent', 'wait'
#: Fence age as a fraction of the takeover time (rule 3a).
FENCE_FRACTION = 0.5
#: Length of the takeover window as a fraction of the takeover time (rule 2).
WINDOW_FRACTION = 0.5
#: Wall seconds after a gap in which a member takes over nothing (unless commanded): after a
#: partition heals, the partner's answers come behind the backlog the links retransmit,
#: seconds late (3.9 s seen here after 1.7 s cut off), and would look missing.
REJOIN_GRACE_S = 5.0
#: Rule 5 acts on a sample at most this many takeover times old (history is not current).
CURRENT_TAKEOVERS = 3.0
#: Samples without a partner's answer after which a standing-by member drives (rule 5):
#: one, so that the valves have a driver again before the supervisor's health counts two
#: samples unanswered (and falls back from a lost MPC).
SILENT_SAMPLES = 1


def member_name(primary_name: str, role: str) -> str:
    """The node name of the ``role`` member of the pair whose primary is ``primary_name``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    return primary_name + (STANDBY_SUFFIX if role == STANDBY else '')


def primary_of(name: str) -> str:
    """The primary's name of the pair ``name`` belongs to (itself for a primary)."""
    return name[:-len(STANDBY_SUFFIX)] if name.endswith(STANDBY_SUFFIX) else name


def role_of(name: str) -> str:
    """The role the member named ``name`` has by its name (PRIMARY or STANDBY)."""
    return STANDBY if name.endswith(STANDBY_SUFFIX) else PRIMARY


def role_in_args(argv) -> str:
    """The role a command line's ``-p role:=...`` gives (primary if none), for the node name."""
    return STANDBY if re.search(r'(?:^|\s)role:=standby(?:\s|$)', ' '.join(argv or [])) \
        else PRIMARY


class Arbiter:
    """One member's view of its pair (rules in the module docstring)."""

    def set_takeover(self, takeover_s: float, fence_s: Optional[float] = None) -> None:
        """The pair's timing [s of wall time]: ``takeover_s`` (0: lockstep, no takeover on
        time) and ``fence_s`` (default FENCE_FRACTION of it); from the next decision on."""
        if not takeover_s >= 0.0:
            raise ValueError(f'takeover_s must be >= 0, got {takeover_s}')
        fence_s = FENCE_FRACTION * takeover_s if fence_s is None else fence_s
        if takeover_s and not 0.0 < fence_s < takeover_s:
            raise ValueError(f'fence_s must be in (0, takeover_s), got {fence_s}')
        self.takeover_s, self.fence_s = takeover_s, fence_s

    def __init__(self, name: str, role: str, dt_s: float, takeover_s: float = 0.0,
                 fence_s: Optional[float] = None, partner_known: bool = False,
                 started_s: float = 0.0, grace_s: float = 0.0):
        if role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
        self.name = name
        self.role = role
        self.partner = member_name(primary_of(name), STANDBY if role == PRIMARY else PRIMARY)
        self.dt_s = dt_s
        self.set_takeover(takeover_s, fence_s)
        self.partner_known = partner_known
        self.driving = role == PRIMARY and not partner_known
        #: No takeover before started_s + grace_s (rule 2).
        self.started_s = started_s
        self.grace_s = grace_s
        #: The member a drive command named (None: none yet).
        self.commanded: Optional[str] = None
        #: Why the role last changed (for the log and the heartbeat).
        self.reason = 'primary: drives' if self.driving else 'stands by'
        self._partner_answers: Set[int] = set()
        self._last_reply: Optional[int] = None
        self._pending: Optional[Tuple[int, float]] = None
        #: When this member last came back from a gap (its reply not of the next sample).
        self._rejoined_s = -math.inf
        #: Rule 5: the samples the partner left unanswered, for the pending sample.
        self._liveness: tuple = ()
        #: The last sample at which this member stood by (it takes over nothing up to it).
        self._yielded: Optional[int] = None
        #: Samples this member computed while standing by (rule 5).
        self._followed: list = []

    # --- inputs -------------------------------------------------------------------------

    def partner_seen(self) -> None:
        """The partner exists (its node is in the graph, or it answered)."""
        self.partner_known = True

    def partner_answered(self, t_s: float) -> None:
        """The partner published its answer to sample ``t_s`` (rule 4)."""
        key = stamp_key(t_s)
        self.partner_known = True
        self._partner_answers.add(key)
        if len(self._partner_answers) > 64:
            self._partner_answers = set(sorted(self._partner_answers)[-32:])
        if self._pending is not None and self._pending[0] <= key:
            self._pending = None
        if self.driving and self._last_reply is not None and key >= self._last_reply \
                and not self.wins():
            self._stand_by(f'partner {self.partner} drives too (t = {t_s:g} s)')

    def idle(self, t_s: float) -> None:
        """Sample ``t_s`` is another controller's (the MPC's, or the stations'): followed."""
        self._last_reply = stamp_key(t_s)
        self._pending = None

    def command(self, name: str) -> None:
        """A drive command naming ``name`` (rule 5); other pairs' commands are ignored."""
        if name not in (self.name, self.partner):
            return
        self.commanded = name
        if name == self.partner and self.driving:
            self._stand_by(f'commanded: {name} drives')

    def wins(self) -> bool:
        """Whether this member drives when both do (rule 4)."""
        if self.commanded is not None:
            return self.commanded == self.name
        return self.role == STANDBY

    # --- the decision -------------------------------------------------------------------

    def reply(self, t_s: float, reference_s: float, now_s: float) -> str:
        """This member's reply to sample ``t_s`` is ready: PUBLISH, SILENT or WAIT (poll)."""
        key = stamp_key(t_s)
        # A member's first reply follows nothing: a fresh primary drives from it (rule 1).
        continuing = self._last_reply is None or \
            self._last_reply == stamp_key(t_s - self.dt_s)
        self._last_reply = key
        if self.driving:
            if not self.partner_known or self.takeover_s == 0.0:
                return PUBLISH
            if now_s - reference_s > self.fence_s:
                self._stand_by(f'reply to t = {t_s:g} s {1e3 * (now_s - reference_s):.0f} ms '
                               f'after its inputs')
            elif not continuing:
                self._stand_by(f'missed the samples before t = {t_s:g} s')
            else:
                return PUBLISH
        if key in self._partner_answers or self.takeover_s == 0.0:
            return SILENT
        self._followed.append(key)
        del self._followed[:-8]
        # The member that wins a tie (rule 4) waits the fewest samples: never both at once.
        silent = SILENT_SAMPLES + (not self.wins())
        step = stamp_key(self.dt_s)
        before = [key - j * step for j in range(1, silent + 1)]
        # Only a current sample (not history a restarted member catches up on), and not in
        # the discovery grace.
        current = now_s - reference_s < CURRENT_TAKEOVERS * self.takeover_s and \
            (now_s >= self.started_s + self.grace_s or self.commanded == self.name)
        if current and all(b in self._followed and b not in self._partner_answers
                           for b in before):
            # Due at once, but decided in due(): a partner's answer queued behind this
            # sample's inputs is taken first (the node defers the decision).
            self._pending = (key, reference_s)
            self._liveness = before
            return WAIT
        self._liveness = ()
        if not continuing:
            self._rejoined_s = now_s
            # Back from a gap (a partition healing, a hang): the partner's answers may still
            # be queued behind the backlog; follow a sample before any takeover on time.
            return SILENT
        self._pending = (key, reference_s)
        return WAIT

    def due(self, now_s: float) -> Optional[float]:
        """Stamp [s] of the pending sample to take over now (rule 2), else None."""
        # A commanded member's partner stands by on the command: no grace then.
        in_grace = now_s < max(self.started_s + self.grace_s, self._rejoined_s + REJOIN_GRACE_S)
        if self.driving or self._pending is None or self.takeover_s == 0.0 or (
                in_grace and self.commanded != self.name):
            return None
        key, reference_s = self._pending
        if self._liveness:
            if key not in self._partner_answers and not any(
                    b in self._partner_answers for b in self._liveness):
                return key / 1e6
            self._liveness = ()
        if self.commanded == self.partner or (self._yielded is not None and key <= self._yielded):
            return None
        age, delay = now_s - reference_s, self.takeover_s
        # (A nanosecond of slack: the deadline is met at its own instant despite rounding.)
        if key in self._partner_answers or age < delay - 1e-9:
            return None
        if age >= delay + WINDOW_FRACTION * self.takeover_s:
            self._pending = None   # the window closed: this sample is not ours
            return None
        return key / 1e6

    def take_over(self, t_s: float) -> None:
        """Drive from sample ``t_s`` on (after :meth:`due` said so)."""
        self.driving = True
        self._pending = None
        self.reason = f'took over at t = {t_s:g} s: no answer of {self.partner}' + (
            f' to the {len(self._liveness)} sample(s) before' if self._liveness else '')
        self._liveness = ()

    def _stand_by(self, why: str) -> None:
        self.driving = False
        self._yielded = self._last_reply
        self.reason = f'stands by: {why}'

    def state(self) -> dict:
        """For the checkpoint: a restarted member that knew its partner stands by (rule 1)."""
        return {'partner_known': self.partner_known, 'commanded': self.commanded}
