"""The line's alarm system, ISA-18.2: the alarm table, the state machine, the KPIs (pure) and
the alarm node (docs/alarms.md)."""
