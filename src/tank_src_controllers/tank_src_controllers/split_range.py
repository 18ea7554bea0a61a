r"""Split-range block: design by the report's seven-step procedure and the v -> MV mapping.

Design (report section 2.2, eqs. 1-4). Given the range of the internal signal ``v``, the
bounds of each MV and each MV's own controller gain ``K_{C,i}`` (step 3), in the order the
MVs are used (step 5):

.. math::

    K_{C,i} = \alpha_i K_C \quad (3), \qquad
    v^{max} - v^{min} = \sum_i \frac{u_i^{max} - u_i^{min}}{|\alpha_i|} \quad (1), \qquad
    v_i^* = v_{i-1}^* + \frac{u_i^{max} - u_i^{min}}{|\alpha_i|} \quad (4)

Eq. 3 fixes the ratios of the slopes, eq. 1 their scale, so
``|K_C| = (v^max - v^min) / sum_i (Delta u_i / |K_{C,i}|)`` with the sign of the first MV's gain.
For the tanks (v in [-4500, 13500], both MVs 0..9000, gains equal with opposite signs) this
gives ``alpha = (1, -1)`` and the split value ``v* = 4500`` (eqs. 24-29, figure 10).

Mapping. MV ``j`` acts on its segment ``[s_j, s_{j+1}]`` (``s_0 = v_min``): an MV with a
positive slope rises from its minimum, one with a negative slope falls from its maximum:

.. math::

    u_j = \mathrm{clip}(u_j^{start} + \alpha_j (v - s_j),\ u_j^{min},\ u_j^{max}), \qquad
    u_j^{start} = u_j^{min}\ (\alpha_j > 0)\ \text{or}\ u_j^{max}\ (\alpha_j < 0)

Two generalisations keep the slopes and move only the limits:

* ``mv_max`` replaces the design maxima: the bias update of section 3.4 (figure 11) sets
  MV2's maximum to the available inlet flow, so MV2 starts falling from there.
* ``split_max`` places the split values with the *available* ranges (eq. 4 with the current
  maxima); the windup-free structure uses it so that the split sits where the outlet is at the
  flow it can really have.

:meth:`SplitRangeBlock.inverse` is the back-calculation used for tracking: the ``v`` that
produces the applied MVs under the same limits.

The mapping runs several times per tank and sample: it writes the min and max of two floats
as conditional expressions in the builtins' order (``max(a, b)`` is ``b if b > a else a``),
the same result bit for bit without a builtin call.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple


@dataclass(frozen=True)
class SplitRangeDesign:
    """Result of the seven-step procedure: slopes, split values and the SRC gain."""

    v_min: float
    v_max: float
    mv_min: Tuple[float, ...]
    mv_max: Tuple[float, ...]
    alphas: Tuple[float, ...]
    #: s_0 = v_min, s_1 = v*_1, ..., s_n = v_max.
    split_values: Tuple[float, ...]
    #: Gain of the SRC's controller K_C (eq. 3).
    kc: float


def design_split_range(v_range: Tuple[float, float],
                       mv_bounds: Sequence[Tuple[float, float]],
                       mv_gains: Sequence[float]) -> SplitRangeDesign:
    """Steps 1-7: slopes from eqs. 1 and 3, split values from eq. 4."""
    v_min, v_max = float(v_range[0]), float(v_range[1])
    if not v_max > v_min:
        raise ValueError(f'v range {v_range} is empty')
    if len(mv_bounds) != len(mv_gains) or not mv_gains:
        raise ValueError('need one gain per MV and at least one MV')
    spans = [float(hi) - float(lo) for lo, hi in mv_bounds]
    if any(span <= 0 for span in spans) or any(g == 0 or not math.isfinite(g) for g in mv_gains):
        raise ValueError('each MV needs a non-empty range and a finite non-zero gain')
    kc_abs = (v_max - v_min) / sum(span / abs(g) for span, g in zip(spans, mv_gains))
    kc = math.copysign(kc_abs, mv_gains[0])
    alphas = tuple(g / kc for g in mv_gains)
    splits = [v_min]
    for span, alpha in zip(spans, alphas):
        splits.append(splits[-1] + span / abs(alpha))
    return SplitRangeDesign(v_min, v_max,
                            tuple(float(lo) for lo, _ in mv_bounds),
                            tuple(float(hi) for _, hi in mv_bounds),
                            alphas, tuple(splits), kc)


class SplitRangeBlock:
    """Maps the internal signal v to the MVs (figure 10), with optional moved limits."""

    #: How many split_max tuples' segment starts a block keeps (a station asks for the same
    #: few, the limits in force, several times a sample).
    _CACHED_SPLITS = 16

    def __init__(self, design: SplitRangeDesign):
        self.design = design
        self._starts: dict = {}
        #: The split_max asked for last and its starts: the same tuple comes several times a
        #: sample (the law's limits in force), recognised without hashing it.
        self._last_split = self._last_starts = None
        #: (alpha_j, u_j^min, u_j^max) per MV, in order: read every sample.
        self._mvs = tuple(zip(design.alphas, design.mv_min, design.mv_max))

    def segment_starts(self, split_max: Optional[Sequence[float]] = None) -> Tuple[float, ...]:
        """Split values s_0..s_n; with ``split_max`` they follow the available MV ranges."""
        d = self.design
        if split_max is None:
            return d.split_values
        if split_max is self._last_split:
            return self._last_starts
        key = tuple(split_max)
        starts = self._starts.get(key)
        if starts is None:
            values = [d.v_min]
            for lo, hi, alpha in zip(d.mv_min, key, d.alphas):
                values.append(values[-1] + max(hi - lo, 0.0) / abs(alpha))
            starts = tuple(values)
            if len(self._starts) >= self._CACHED_SPLITS:
                self._starts.clear()
            self._starts[key] = starts
        if isinstance(split_max, tuple):   # immutable: safe to recognise by identity
            self._last_split, self._last_starts = split_max, starts
        return starts

    def outputs(self, v: float, mv_max: Optional[Sequence[float]] = None,
                split_max: Optional[Sequence[float]] = None) -> Tuple[float, ...]:
        """MV values for ``v``; ``mv_max`` moves the maxima (bias), ``split_max`` the splits."""
        starts = self.segment_starts(split_max)
        out = []
        for j, (alpha, lo, design_max) in enumerate(self._mvs):
            hi = design_max if mv_max is None else mv_max[j]
            if lo > hi:   # max(hi, lo)
                hi = lo
            u = (lo if alpha > 0 else hi) + alpha * (v - starts[j])
            out.append(hi if u > hi else lo if u < lo else u)
        return tuple(out)

    def inverse(self, applied: Sequence[float], mv_max: Optional[Sequence[float]] = None,
                split_max: Optional[Sequence[float]] = None, tol: float = 1e-9) -> float:
        """Back-calculation: the v at which :meth:`outputs` gives the ``applied`` MVs.

        The MVs act in order, so the last MV that is away from its resting value (its start
        value) is the one acting and fixes v on its segment; if none is, v is at ``s_0``.
        """
        starts = self.segment_starts(split_max)
        mvs = self._mvs
        for j in range(len(mvs) - 1, -1, -1):
            alpha, lo, design_max = mvs[j]
            hi = design_max if mv_max is None else mv_max[j]
            if lo > hi:   # max(hi, lo)
                hi = lo
            u = applied[j]   # min(max(u, lo), hi)
            if lo > u:
                u = lo
            if hi < u:
                u = hi
            rest = lo if alpha > 0 else hi
            if abs(u - rest) > tol:
                start, end = starts[j], starts[j + 1]
                v = start + (u - rest) / alpha   # min(max(v, start), end)
                if start > v:
                    v = start
                return end if end < v else v
        return starts[0]
