#!/usr/bin/env python3
"""Benchmark (not a test): the distributed system's speed, start-up and memory, separate
against composed, its pacing in real time, and the cost of a DDS round trip.

1. Lockstep, 3 tanks, 5 processes (plant, supervisor, 3 stations), q3_plug, 300 simulated
   minutes: simulated minutes per wall second (aim: >= 900x real time, i.e. < 20 s).
   ``--skip-long`` leaves it out.
2. Lockstep by line length (``--lengths``, default 3, 20 and MAX_TANKS (50) tanks), 30
   simulated minutes of src_tracking on q3_plug each (the plug at 10 min, dt 10 s), one run
   after the other, each line twice: separate (every node its own process) and composed
   (``run_system.py --compose``: every node but the plant in one container process). One row
   per line length::

       N tanks: separate Ax (start-up S s, RSS M MB), composed Bx (start-up S s, RSS M MB)

   x is simulated over wall time of the sample loop; the start-up is run_system.py's "nodes
   up and matched" time; RSS is the peak, over the run, of the summed VmRSS of the line's
   processes (polled from /proc every POLL_S, so a peak shorter than that can be missed; MB
   is 2**20 bytes). The line's processes are every descendant of the run_system.py process
   (plant, stations, supervisor, alarms, mpc, container); the run_system.py process itself
   (the coordinator and recorder, the same in both modes) is not counted. A second line gives
   composed / separate: the speed-up, the start-up and the RSS ratio, against the issue's aims
   at MAX_TANKS (>= 8x faster, start-up <= 5 s, RSS <= 1/4 of separate).
3. A DDS round trip between two rclpy processes (localhost discovery, a domain of its own):
   the median of RT_COUNT ping-pongs after matching, and what a composed 3-tank sample costs
   in round trips::

       3 tanks: a composed sample costs Y round trips (T ms; round trip R ms)

   with T the wall ms per sample of a composed 3-tank run of SAMPLE_COST_MIN simulated
   minutes (1,800 samples) made for it. The 30-minute runs of item 2 are too short for a
   per-sample cost: at 3 tanks composed their 180 samples take 0.5-1.5 s of wall time, in
   which the first samples' start and the run's end weigh, and the machine's noise of a
   moment.
4. Real time at 60x over two simulated minutes: wall time of the run against the simulated
   time / 60, from the plant's own samples (aim: within 5 %). ``--skip-realtime`` leaves it
   out.

All are measured in one run of this script; wall times come from run_system.py's own report
of the sample loop (start-up excluded). Quick smoke run::

    scripts/bench_system.py --lengths 3 --skip-realtime --skip-long
"""
import argparse
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
import tempfile
import time

from ros2_lite.api.ament import ros_environment
from ros2_lite.api.domain import unique_domain_id
from tank_msgs_py.param_table import MAX_TANKS

SCRIPT = Path(__file__).resolve().parent / 'run_system.py'
LINE_LENGTHS = (3, 20, MAX_TANKS)
DT_S = 10.0
#: Seconds between two samples of the line's memory.
POLL_S = 0.2
#: Wall seconds one run_system.py run may take before it is stopped.
RUN_LIMIT_S = 1800.0
#: Ping-pongs timed for the round trip (after the warm-up).
#: Simulated minutes of the composed 3-tank run that gives the cost of a sample (item 3).
SAMPLE_COST_MIN = 300
RT_COUNT = 500
RT_WARMUP = 20
#: Wall seconds for the two round-trip processes to match, and for all the ping-pongs.
RT_MATCH_S = 30.0
RT_LIMIT_S = 120.0
#: The issue's aims at MAX_TANKS, composed against separate.
AIM_SPEEDUP, AIM_STARTUP_S, AIM_RSS_RATIO = 8.0, 5.0, 0.25


# -- memory of a process tree (/proc) -------------------------------------------------------

def _parents():
    """pid -> ppid of every process now listed in /proc (those gone meanwhile are skipped)."""
    parents = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as stat:
                text = stat.read()
        except OSError:
            continue
        # comm, in parentheses, may hold spaces and ')': the fields follow the last ')'.
        fields = text.rpartition(')')[2].split()
        if len(fields) >= 2:
            parents[int(entry)] = int(fields[1])
    return parents


def descendants(root):
    """The pids of every process whose ancestry leads to ``root`` (``root`` excluded)."""
    children = {}
    for pid, ppid in _parents().items():
        children.setdefault(ppid, []).append(pid)
    found, todo = [], list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, ()))
    return found


def rss_kb(pid):
    """VmRSS of ``pid`` in kB; 0 for a process gone, a zombie or one without memory."""
    try:
        with open(f'/proc/{pid}/status') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def tree_rss_kb(root):
    """Summed VmRSS (kB) of ``root``'s descendants, not counting ``root`` itself."""
    return sum(rss_kb(pid) for pid in descendants(root))


# -- running a child in its own process group -------------------------------------------

def exited(proc) -> bool:
    """Whether ``proc`` has ended, without reaping it: until :meth:`Popen.wait` reaps it, its
    PID, and so its process group's ID, cannot name another process."""
    return os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None


def stop_group(proc, grace_s=10.0):
    """Stop ``proc``'s own process group (and only it): SIGTERM, ``grace_s`` for the leader
    to end, then SIGKILL to whatever is left of the group; then reap the leader. The group is
    the one ``start_new_session`` gave it (pgid == its pid), and the leader is reaped last,
    so every signal goes to this group. A leader reaped before (``returncode`` set) is not
    signalled: its group's ID may be another's by now."""
    if proc.returncode is None:
        os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while not exited(proc) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def run(*args, tmp):
    """Run run_system.py with ``args`` (lockstep unless told), return its report and the
    peak RSS of its line: dict(samples, wall, up, rss_mb). ``up`` is None when not printed."""
    out_path, err_path = Path(tmp) / 'bench_stdout.txt', Path(tmp) / 'bench_stderr.txt'
    peak_kb = 0
    with open(out_path, 'w') as out, open(err_path, 'w') as err:
        proc = subprocess.Popen([sys.executable, str(SCRIPT), *args, '--no-plot'],
                                stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                start_new_session=True)
        try:
            deadline = time.monotonic() + RUN_LIMIT_S
            while not exited(proc):
                if time.monotonic() > deadline:
                    raise RuntimeError(f'run_system.py {" ".join(args)}: no end after '
                                       f'{RUN_LIMIT_S:g} s')
                peak_kb = max(peak_kb, tree_rss_kb(proc.pid))
                time.sleep(POLL_S)
        finally:
            stop_group(proc)
    text = out_path.read_text()
    if proc.returncode != 0:
        tail = '\n'.join(err_path.read_text().splitlines()[-20:])
        raise RuntimeError(f'run_system.py {" ".join(args)} exited with {proc.returncode}:'
                           f'\n{tail}')
    samples, wall = re.search(r'(\d+) samples in ([\d.]+) s wall', text).groups()
    up = re.search(r'nodes up and matched after ([\d.]+) s', text)
    return dict(samples=int(samples), wall=float(wall), up=float(up.group(1)) if up else None,
                rss_mb=peak_kb / 1024.0)


# -- a DDS round trip between two processes ---------------------------------------------

_RT_COMMON = '''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
MATCH_S = float(sys.argv[1])
rclpy.init()
'''

#: Answers every ping with the same message, once its publisher has matched.
_RT_PONG = _RT_COMMON + '''
node = rclpy.create_node('bench_pong')
pub = node.create_publisher(Float64MultiArray, 'bench/pong', QOS)
node.create_subscription(Float64MultiArray, 'bench/ping', pub.publish, QOS)
try:
    rclpy.spin(node)
except BaseException:
    pass
'''

#: Waits for matching both ways (with a deadline), warms up, times the ping-pongs and
#: prints the median round trip in ms.
_RT_PING = _RT_COMMON + '''
count, warmup = int(sys.argv[2]), int(sys.argv[3])
node = rclpy.create_node('bench_ping')
got = []
pub = node.create_publisher(Float64MultiArray, 'bench/ping', QOS)
sub = node.create_subscription(Float64MultiArray, 'bench/pong',
                               lambda msg: got.append(msg.data[0]), QOS)
deadline = time.monotonic() + MATCH_S
while pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0:
    if time.monotonic() > deadline:
        sys.exit('round trip: no match')
    rclpy.spin_once(node, timeout_sec=0.05)


def ping(seq, timeout_s):
    got.clear()
    pub.publish(Float64MultiArray(data=[float(seq)]))
    end = time.monotonic() + timeout_s
    while float(seq) not in got:
        if time.monotonic() > end:
            return False
        rclpy.spin_once(node, timeout_sec=timeout_s)
    return True


# The pong's own publisher may match a little later: ping until it answers.
seq = 0
while not ping(seq, 0.2):
    seq += 1
    if time.monotonic() > deadline:
        sys.exit('round trip: no answer')
trips = []
for i in range(warmup + count):
    seq += 1
    start = time.perf_counter()
    if not ping(seq, 5.0):
        sys.exit(f'round trip: ping {seq} lost')
    trips.append(time.perf_counter() - start)
trips = sorted(trips[warmup:])
print(f'median round trip {1000.0 * trips[len(trips) // 2]:.4f} ms', flush=True)
'''


def round_trip_ms(domain_id, count=RT_COUNT):
    """Median wall ms of a ping-pong between two rclpy processes on ``domain_id``."""
    env = ros_environment(domain_id)
    argv = [str(RT_MATCH_S), str(count), str(RT_WARMUP)]
    procs = []
    try:
        with tempfile.TemporaryFile('w+') as err:
            procs.append(subprocess.Popen([sys.executable, '-c', _RT_PONG, *argv], env=env,
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=err, start_new_session=True))
            ping = subprocess.Popen([sys.executable, '-c', _RT_PING, *argv], env=env,
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=err, text=True, start_new_session=True)
            procs.append(ping)
            try:
                out, _ = ping.communicate(timeout=RT_MATCH_S + RT_LIMIT_S)
            except subprocess.TimeoutExpired:
                raise RuntimeError('round trip: no end') from None
            found = re.search(r'median round trip ([\d.]+) ms', out)
            if ping.returncode != 0 or found is None:
                err.seek(0)
                raise RuntimeError(f'round trip failed ({ping.returncode}): {err.read()[-2000:]}')
            return float(found.group(1))
    finally:
        for proc in procs:
            stop_group(proc, grace_s=5.0)


# -- the report -------------------------------------------------------------------------

def line_runs(tanks, tmp):
    """The separate and the composed run of a line of ``tanks`` tanks, 30 simulated min."""
    base = ('--structure', 'src_tracking', '--scenario', 'q3_plug', '--tanks', str(tanks),
            '--duration', '30', '--dt', f'{DT_S:g}')
    separate = run(*base, '--out', f'{tmp}/separate_{tanks}', tmp=tmp)
    composed = run(*base, '--compose', '--out', f'{tmp}/composed_{tanks}', tmp=tmp)
    return separate, composed


def speed(result):
    return result['samples'] * DT_S / result['wall']


def describe(result):
    up = 'n/a' if result['up'] is None else f'{result["up"]:.1f}'
    return f'{speed(result):.0f}x (start-up {up} s, RSS {result["rss_mb"]:.0f} MB)'


def ratios(tanks, separate, composed):
    text = f'  composed/separate: speed {speed(composed) / speed(separate):.2f}x'
    if separate['up'] and composed['up'] is not None:
        text += (f', start-up {composed["up"] / separate["up"]:.2f} '
                 f'({composed["up"]:.1f} s)')
    if separate['rss_mb'] > 0:
        text += f', RSS {composed["rss_mb"] / separate["rss_mb"]:.2f}'
    if tanks == MAX_TANKS:
        text += (f'; aims at {MAX_TANKS} tanks: >= {AIM_SPEEDUP:g}x faster, start-up '
                 f'<= {AIM_STARTUP_S:g} s, RSS <= 1/{1.0 / AIM_RSS_RATIO:g}')
    return text


def lengths(text):
    try:
        values = tuple(int(v) for v in text.split(',') if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a comma list of tank counts, got '{text}'")
    if not values or any(v < 1 or v > MAX_TANKS for v in values):
        raise argparse.ArgumentTypeError(f'tank counts must be 1..{MAX_TANKS}')
    return values


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--lengths', type=lengths, default=LINE_LENGTHS,
                        help='comma list of line lengths (default: '
                             f'{",".join(map(str, LINE_LENGTHS))})')
    parser.add_argument('--skip-realtime', action='store_true',
                        help='leave out the real-time x60 run')
    parser.add_argument('--skip-long', action='store_true',
                        help='leave out the 300-minute lockstep run')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_long:
            result = run('--structure', 'src_tracking', '--scenario', 'q3_plug', '--out',
                         f'{tmp}/lockstep', tmp=tmp)
            sim_min = result['samples'] * 10.0 / 60.0
            print(f'lockstep: {sim_min:g} simulated min in {result["wall"]:.2f} s wall = '
                  f'{sim_min * 60.0 / result["wall"]:.0f}x real time (aim >= 900x)',
                  flush=True)
        print('lockstep by line length, 30 simulated min each, separate vs composed:',
              flush=True)
        for tanks in args.lengths:
            separate, composed = line_runs(tanks, tmp)
            print(f'{tanks} tanks: separate {describe(separate)}, '
                  f'composed {describe(composed)}', flush=True)
            print(ratios(tanks, separate, composed), flush=True)
        composed_3 = run('--structure', 'src_tracking', '--scenario', 'q3_plug',
                         '--duration', str(SAMPLE_COST_MIN), '--dt', f'{DT_S:g}', '--compose',
                         '--out', f'{tmp}/composed_3', tmp=tmp)
        trip = round_trip_ms(unique_domain_id())
        sample_ms = 1000.0 * composed_3['wall'] / composed_3['samples']
        print(f'3 tanks: a composed sample costs {sample_ms / trip:.1f} round trips '
              f'({sample_ms:.2f} ms; round trip {trip:.3f} ms)', flush=True)
        if not args.skip_realtime:
            duration = 2.0
            result = run('--structure', 'src_tracking', '--scenario', 'q3_plug',
                         '--realtime', '--speed', '60', '--duration', str(duration),
                         '--out', f'{tmp}/realtime', tmp=tmp)
            wall = result['wall']
            expected = duration * 60.0 / 60.0
            print(f'realtime x60: {duration:g} simulated min in {wall:.3f} s wall, expected '
                  f'{expected:.3f} s: pacing error {100.0 * (wall - expected) / expected:+.1f} %'
                  f' (aim within 5 %; includes the wait for the first sample)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
