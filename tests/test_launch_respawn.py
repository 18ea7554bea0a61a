"""Respawning children: the pure policy (no processes), then ProcessGroup with real children.

The process tests start short-lived ``python -c`` children, kill some with SIGKILL, and wait
with deadline loops only (no fixed sleeps, no timing assertions); every child is stopped in a
finally.
"""
import json
import os
import signal
import stat
import sys

import pytest
from ros2_lite.api import graph
from tank_launch.children import open_child, process_start_ticks
from tank_launch.processes import DEAD, LOST, ManagedProcess, ProcessGroup, RESTARTED
from tank_launch.respawn import Decision, NO_RESPAWN, RespawnPolicy

TIMEOUT_S = 30.0

# ---------------------------------------------------------------- policy (pure)


def test_backoff_grows_by_the_factor_up_to_the_cap():
    policy = RespawnPolicy(respawn_delay_s=0.5, backoff_factor=2.0, max_delay_s=3.0)
    assert [policy.delay_s(n) for n in range(1, 6)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_backoff_factor_one_is_a_fixed_delay_and_zero_delay_stays_zero():
    assert {RespawnPolicy(respawn_delay_s=2.0, backoff_factor=1.0).delay_s(n)
            for n in range(1, 50)} == {2.0}
    assert RespawnPolicy(respawn_delay_s=0.0, max_delay_s=0.0).delay_s(7) == 0.0


def test_backoff_of_a_huge_restart_number_is_the_cap():
    # 2.0 ** 5000 overflows a float: the cap, not an OverflowError.
    assert RespawnPolicy(max_delay_s=30.0).delay_s(5000) == 30.0


@pytest.mark.parametrize('policy, code, attempts, uptime_s, expected', [
    (RespawnPolicy(restart='no'), -9, 0, None, Decision(False, None, 0, 'respawn off')),
    (RespawnPolicy(), 0, 0, None, Decision(False, None, 0, 'clean exit (code 0)')),
    (RespawnPolicy(respawn_delay_s=1.0), 1, 0, None, Decision(True, 1.0, 1, 'respawn 1')),
    # A signal is a failure, SIGTERM too: an orderly stop never reaches the policy.
    (RespawnPolicy(respawn_delay_s=1.0), -signal.SIGTERM, 1, None,
     Decision(True, 2.0, 2, 'respawn 2')),
    (RespawnPolicy(restart='always', respawn_delay_s=1.0), 0, 0, None,
     Decision(True, 1.0, 1, 'respawn 1')),
    (RespawnPolicy(max_restarts=2), 1, 2, None,
     Decision(False, None, 0, 'gave up after 2 restarts (max_restarts=2)')),
    (RespawnPolicy(max_restarts=None, respawn_delay_s=1.0), 1, 10**6, None,
     Decision(True, 30.0, 10**6 + 1, f'respawn {10**6 + 1}')),
    (RespawnPolicy(max_restarts=0), 1, 0, None,
     Decision(False, None, 0, 'gave up after 0 restarts (max_restarts=0)')),
    (RespawnPolicy(success_exit_codes=[0, 3]), 3, 0, None,
     Decision(False, None, 0, 'clean exit (code 3)')),
])
def test_decide(policy, code, attempts, uptime_s, expected):
    assert policy.decide(code, attempts, uptime_s) == expected


def test_a_child_that_ran_long_enough_starts_a_new_run_of_failures():
    policy = RespawnPolicy(respawn_delay_s=1.0, max_restarts=3, reset_after_s=60.0)
    assert policy.decide(1, 3, uptime_s=60.0) == Decision(True, 1.0, 1, 'respawn 1')
    assert not policy.decide(1, 3, uptime_s=59.9).restart
    assert not policy.decide(1, 3, uptime_s=None).restart


def test_policy_flags_and_normalised_exit_codes():
    assert not NO_RESPAWN.respawn and RespawnPolicy().respawn
    policy = RespawnPolicy(success_exit_codes=[0, 2])
    assert policy.success_exit_codes == frozenset({0, 2})
    assert hash(policy) == hash(RespawnPolicy(success_exit_codes={2, 0}))
    assert policy.is_failure(-9) and not policy.is_failure(2)


@pytest.mark.parametrize('kwargs, message', [
    ({'restart': 'on-abort'}, 'restart must be one of no, on-failure, always'),
    ({'restart': True}, 'restart must be one of'),
    ({'respawn_delay_s': -1.0}, 'respawn_delay_s must be finite and >= 0'),
    ({'respawn_delay_s': float('nan')}, 'respawn_delay_s must be finite'),
    ({'respawn_delay_s': '1'}, 'respawn_delay_s must be a number of seconds'),
    ({'max_delay_s': float('inf')}, 'max_delay_s must be finite'),
    ({'respawn_delay_s': 5.0, 'max_delay_s': 1.0}, r'max_delay_s \(1.0\) must be at least'),
    ({'max_restarts': -1}, r'max_restarts must be an integer >= 0 or None \(no limit\)'),
    ({'max_restarts': 2.0}, 'max_restarts must be an integer'),
    ({'max_restarts': True}, 'max_restarts must be an integer'),
    ({'backoff_factor': 0.5}, 'backoff_factor must be a finite number >= 1'),
    ({'backoff_factor': float('inf')}, 'backoff_factor must be a finite number >= 1'),
    ({'reset_after_s': 0.0}, 'reset_after_s must be finite and > 0'),
    ({'success_exit_codes': 0}, 'success_exit_codes must be a collection of integers'),
    ({'success_exit_codes': ['0']}, 'success_exit_codes must be integers'),
])
def test_bad_policy_values_raise_a_clear_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RespawnPolicy(**kwargs)


@pytest.mark.parametrize('call, message', [
    (lambda p: p.delay_s(0), 'attempt must be an integer >= 1'),
    (lambda p: p.decide(1, -1), 'attempts must be an integer >= 0'),
])
def test_bad_arguments_raise_a_clear_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call(RespawnPolicy())


# ---------------------------------------------------------------- processes

# Prints its PID, then sleeps (SIGTERM's default action ends it: -15) or exits with a code.
CHILD = '''\
import os, sys, time
print(f'run {os.getpid()}', flush=True)
if sys.argv[1] == 'sleep':
    time.sleep(60)
sys.exit(int(sys.argv[1]) if sys.argv[1] != 'sleep' else 0)
'''

FAST = RespawnPolicy(respawn_delay_s=0.01, max_delay_s=0.1)


def child(tmp_path, name, mode):
    return ManagedProcess(name, [sys.executable, '-c', CHILD, mode], dict(os.environ),
                          log_path=tmp_path / f'{name}.log')


def poll_until(group, predicate, timeout_s=TIMEOUT_S):
    """Poll the group until ``predicate(events so far)`` holds; return those events."""
    events = []

    def done():
        events.extend(group.poll())
        return predicate(events)

    assert graph.wait_for(done, timeout_s), f'not within {timeout_s} s: {events}'
    return events


def read_status(path):
    with open(path) as status:
        return json.load(status)


def entry(proc, restarts):
    """A child's entry in the status file: its PID, start time and restarts."""
    return {'pid': proc.pid, 'start_ticks': proc.start_ticks, 'restarts': restarts}


def test_a_child_of_another_run_is_signalled_by_pidfd_and_a_reused_pid_is_refused(tmp_path):
    """open_child (for tools that signal a run's node): it holds the process the status file
    names, says when it exits, and refuses an entry whose PID names another process now
    (a PID reused after a wrap, simulated by a start time that is not the process's)."""
    status_path = tmp_path / 'processes.json'
    group = ProcessGroup(status_path, policy=NO_RESPAWN)
    try:
        proc = group.add(child(tmp_path, 'plant', 'sleep'), start=True)
        assert proc.wait_for_output(r'^run \d+$', TIMEOUT_S)
        with open_child(status_path, 'plant', TIMEOUT_S) as handle:
            assert handle.pid == proc.pid and handle.alive()
            assert handle.send_signal(signal.SIGKILL)
            assert graph.wait_for(lambda: not handle.alive(), TIMEOUT_S), handle
            assert proc.wait(TIMEOUT_S) == -signal.SIGKILL
            assert not handle.send_signal(signal.SIGKILL)   # gone: nothing else is hit
        other = group.add(child(tmp_path, 'supervisor', 'sleep'), start=True)
        stale = dict(read_status(status_path))
        stale['supervisor'] = dict(stale['supervisor'], start_ticks=other.start_ticks - 1)
        stale_path = tmp_path / 'stale.json'
        stale_path.write_text(json.dumps(stale))
        with pytest.raises(ProcessLookupError, match='no longer the process'):
            open_child(stale_path, 'supervisor', TIMEOUT_S)
        assert other.poll() is None, 'the refused entry\'s process was hit'
        with pytest.raises(TimeoutError):
            open_child(status_path, 'mpc', 0.1)
    finally:
        group.stop_all()


def test_managed_process_restart_appends_to_its_log(tmp_path):
    proc = child(tmp_path, 'once', '4').start()
    try:
        first_pid = proc.pid
        assert proc.wait(TIMEOUT_S) == 4
        assert proc.restart() is proc
        assert proc.pid != first_pid and proc.restarts == 1
        assert proc.wait(TIMEOUT_S) == 4
        log = proc.output()
        assert f'run {first_pid}\n' in log and f'run {proc.pid}\n' in log
        assert f'restart 1, pid {first_pid} ended with exit code 4' in log
        assert proc.output(current_run=True) == f'run {proc.pid}\n'
        # Waiting for a line only looks at the current run, not at the previous one's output.
        assert proc.wait_for_output(f'run {first_pid}', TIMEOUT_S) is None
    finally:
        proc.stop()


def test_managed_process_restart_stops_a_running_process_first(tmp_path):
    proc = child(tmp_path, 'sleeper', 'sleep').start()
    try:
        assert proc.wait_for_output(r'^run \d+$', TIMEOUT_S)
        first_pid = proc.pid
        proc.restart(timeout_s=TIMEOUT_S)
        assert f'pid {first_pid} ended with exit code {-signal.SIGTERM}' in proc.output()
        assert proc.wait_for_output(f'^run {proc.pid}$', TIMEOUT_S)
        assert proc.poll() is None
    finally:
        assert proc.stop() == -signal.SIGTERM


def test_managed_process_restart_before_start_is_an_error(tmp_path):
    with pytest.raises(RuntimeError, match='never started'):
        child(tmp_path, 'idle', '0').restart()


def test_a_killed_child_is_respawned_and_the_status_file_follows(tmp_path):
    status_path = tmp_path / 'processes.json'
    group = ProcessGroup(status_path, policy=FAST)
    try:
        proc = group.add(child(tmp_path, 'plant', 'sleep'), start=True)
        first_pid = proc.pid
        assert read_status(status_path) == {'plant': entry(proc, 0)}
        assert proc.wait_for_output(r'^run \d+$', TIMEOUT_S)
        proc.send_signal(signal.SIGKILL)
        events = poll_until(group, lambda evs: any(e.kind == RESTARTED for e in evs))
        lost, restarted = events
        assert (lost.kind, lost.name, lost.pid, lost.exit_code, lost.restarts, lost.delay_s) == (
            LOST, 'plant', first_pid, -signal.SIGKILL, 0, 0.01)
        assert (restarted.pid, restarted.exit_code, restarted.new_pid, restarted.restarts) == (
            first_pid, -signal.SIGKILL, proc.pid, 1)
        assert restarted.lost_wall_s == lost.lost_wall_s and restarted.restart_wall_s
        assert proc.pid != first_pid and group.state('plant') == 'running'
        assert read_status(status_path) == {'plant': entry(proc, 1)}
        assert group.events == events and group.poll() == []
        assert proc.wait_for_output(f'^run {proc.pid}$', TIMEOUT_S)
        assert f'run {first_pid}' in proc.output()  # the log kept the first run
        assert 'exited with code -9: restart 1 in 0.01 s' in str(lost)
        assert json.dumps(restarted.as_dict())
    finally:
        group.stop_all()
    assert not [p for p in os.listdir(tmp_path) if p.endswith('.tmp')]


def test_backoff_then_give_up_leaves_the_child_dead_and_reports_it(tmp_path):
    status_path = tmp_path / 'processes.json'
    group = ProcessGroup(status_path)
    policy = RespawnPolicy(respawn_delay_s=0.01, backoff_factor=3.0, max_restarts=2)
    try:
        proc = group.add(child(tmp_path, 'mpc', '1'), policy, start=True)
        events = poll_until(group, lambda evs: any(e.kind == DEAD for e in evs))
        assert [e.kind for e in events] == [LOST, RESTARTED, LOST, RESTARTED, DEAD]
        assert [e.delay_s for e in events if e.kind == LOST] == [0.01, 0.03]
        assert events[-1].reason == 'gave up after 2 restarts (max_restarts=2)'
        assert events[-1].pid == proc.pid and events[-1].exit_code == 1
        assert group.dead() == ['mpc'] and group.restarts('mpc') == 2
        assert read_status(status_path) == {'mpc': entry(proc, 2)}
        assert proc.output().count('run ') == 3
        assert group.poll() == [] and proc.pid == events[-1].pid  # dead stays dead
    finally:
        group.stop_all()


def test_clean_exit_is_respawned_only_when_the_policy_says_always(tmp_path):
    group = ProcessGroup(policy=FAST)
    try:
        group.add(child(tmp_path, 'on_failure', '0'))
        group.add(child(tmp_path, 'always', '0'),
                  RespawnPolicy(restart='always', respawn_delay_s=0.01, max_restarts=1))
        group.start()
        events = poll_until(group, lambda evs: len([e for e in evs if e.kind == DEAD]) == 2)
        by_name = {name: [(e.kind, e.reason) for e in events if e.name == name]
                   for name in ('on_failure', 'always')}
        assert by_name['on_failure'] == [(DEAD, 'clean exit (code 0)')]
        assert by_name['always'] == [(LOST, 'respawn 1'), (RESTARTED, 'respawn 1'),
                                     (DEAD, 'gave up after 1 restarts (max_restarts=1)')]
    finally:
        group.stop_all()


def test_no_respawn_reports_the_loss_and_restarts_nothing(tmp_path):
    status_path = tmp_path / 'processes.json'
    group = ProcessGroup(status_path, policy=NO_RESPAWN)
    try:
        proc = group.add(child(tmp_path, 'supervisor', 'sleep'), start=True)
        pid = proc.pid
        assert proc.wait_for_output(r'^run \d+$', TIMEOUT_S)
        proc.send_signal(signal.SIGKILL)
        (event,) = poll_until(group, lambda evs: evs)
        assert (event.kind, event.pid, event.exit_code, event.reason) == (
            DEAD, pid, -signal.SIGKILL, 'respawn off')
        assert group.dead() == ['supervisor'] and proc.pid == pid
        assert read_status(status_path) == {'supervisor': entry(proc, 0)}
    finally:
        group.stop_all()


def test_an_orderly_stop_is_not_a_fault(tmp_path):
    # 'waiting' is lost before the stop and its restart is still pending (long delay): the stop
    # cancels it. The others exit by the stop's SIGTERM: no events, no restarts.
    group = ProcessGroup(policy=RespawnPolicy(restart='always', respawn_delay_s=0.01))
    try:
        group.add(child(tmp_path, 'waiting', '5'),
                  RespawnPolicy(respawn_delay_s=600.0, max_delay_s=600.0))
        for i in (1, 2):
            group.add(child(tmp_path, f'src_tank_{i}', 'sleep'))
        group.start()
        for i in (1, 2):
            assert group[f'src_tank_{i}'].wait_for_output(r'^run \d+$', TIMEOUT_S)
        (lost,) = poll_until(group, lambda evs: evs)
        assert (lost.name, lost.kind) == ('waiting', LOST)
        pids = {proc.name: proc.pid for proc in group}
    finally:
        codes = group.stop_all()
    assert codes == {'waiting': 5, 'src_tank_1': -signal.SIGTERM, 'src_tank_2': -signal.SIGTERM}
    assert group.poll() == [] and group.events == [lost]
    assert {proc.name: proc.pid for proc in group} == pids
    assert {group.state(proc.name) for proc in group} == {'stopped'}


def test_an_exit_the_poll_had_not_seen_is_reported_at_the_stop(tmp_path):
    group = ProcessGroup(policy=FAST)
    try:
        proc = group.add(child(tmp_path, 'bag_record', '3'), start=True)
        assert proc.wait(TIMEOUT_S) == 3
    finally:
        assert group.stop('bag_record') == 3
    (event,) = group.poll()
    assert (event.kind, event.exit_code, event.reason) == (DEAD, 3, 'exited before the stop')
    assert group.restarts('bag_record') == 0 and group.stop('bag_record') == 3


def test_status_file_lists_children_once_started_in_the_order_added(tmp_path):
    status_path = tmp_path / 'processes.json'
    group = ProcessGroup(status_path, policy=FAST)
    try:
        group.add(child(tmp_path, 'plant', 'sleep'))
        group.add(child(tmp_path, 'bag_record', 'sleep'))
        assert group.status() == {} and not status_path.exists()
        group.start('plant')
        assert read_status(status_path) == {'plant': entry(group['plant'], 0)}
        group.start('bag_record')
        status = read_status(status_path)
        assert list(status) == ['plant', 'bag_record'] and status == group.status()
        assert all(set(e) == {'pid', 'start_ticks', 'restarts'} and isinstance(e['pid'], int)
                   and e['start_ticks'] == process_start_ticks(e['pid'])
                   for e in status.values())
        with pytest.raises(RuntimeError, match='already started'):
            group.start('plant')
    finally:
        group.stop_all()


def test_a_restart_that_cannot_start_leaves_the_child_dead(tmp_path):
    script = tmp_path / 'node.sh'
    script.write_text('#!/bin/sh\nexit 1\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    group = ProcessGroup(policy=FAST)
    try:
        proc = group.add(ManagedProcess('gone', [str(script)], dict(os.environ),
                                        log_path=tmp_path / 'gone.log'), start=True)
        assert proc.wait(TIMEOUT_S) is not None
        script.unlink()
        events = poll_until(group, lambda evs: any(e.kind == DEAD for e in evs))
        assert [e.kind for e in events] == [LOST, DEAD]
        assert events[-1].reason.startswith('restart failed: ')
        assert group.dead() == ['gone'] and group.restarts('gone') == 0
    finally:
        group.stop_all()


def test_group_argument_errors(tmp_path):
    group = ProcessGroup()
    group.add(child(tmp_path, 'plant', '0'))
    with pytest.raises(ValueError, match="a process named 'plant' is already in the group"):
        group.add(child(tmp_path, 'plant', '0'))
    with pytest.raises(ValueError, match='policy must be a RespawnPolicy'):
        group.add(child(tmp_path, 'mpc', '0'), policy={'restart': 'always'})
    with pytest.raises(ValueError, match='policy must be a RespawnPolicy'):
        ProcessGroup(policy='always')
    with pytest.raises(ValueError, match='stop_timeout_s must be a number of seconds >= 0'):
        ProcessGroup(stop_timeout_s=-1)
    with pytest.raises(KeyError, match="no process named 'supervisor'"):
        group.state('supervisor')
    assert group.stop_all() == {'plant': None}
