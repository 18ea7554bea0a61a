"""Named tuples made once per tank and sample, built without their generated constructor.

``records.from_fields(Cls, (v1, ..., vn))`` makes the same tuple as ``Cls(v1, ..., vn)``:
it is ``tuple.__new__``, so it takes every field, in the class's order, and fills in no
default. A ``typing.NamedTuple``'s generated ``__new__`` is a Python frame; for the records
the stations, the observer and the plant loop make per tank and sample (``StationInputs``,
``StationOutput``, ``DemandMsg``, ``StationReply``, ``Observation``, ``Reading``) that frame
was a measurable part of the in-process simulator's sample (``scripts/bench_simulator.py``).

Nothing checks the length here: a field added to one of those classes must be added at
every ``from_fields`` call that builds it. ``tests/test_core_records.py`` runs the
simulator's structures and the stations' node calls through a checking ``from_fields`` and
fails on a short or long one.
Call it as ``records.from_fields`` (the module's attribute), so that the check sees every
call. Pure: no rclpy.
"""

#: ``from_fields(Cls, values)``: the named tuple ``Cls`` of ``values``, all fields in order.
from_fields = tuple.__new__
