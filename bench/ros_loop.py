#!/usr/bin/env python3
"""The ROS closed loop in real time: rate, late cycles, latency, CPU per node.

    source scripts/env.sh && python bench/ros_loop.py                # 500 Hz and 1 kHz, 10 s each
    python bench/ros_loop.py --rates 250 500 --duration 5 --friction
    python bench/ros_loop.py --hosts one two --priority 0   # also across two hosts (root)

The four installed executables run as separate processes exactly as
``ros2 run`` starts them (plant_node in ``realtime`` mode, every node with
``control_period`` = 1/rate; feedforward_node with ``sync: latest``), in a
fresh DDS domain (LOCALHOST discovery, logs in a temp dir), with
``realtime_priority`` (SCHED_FIFO) ``--priority`` for plant, ik and
feedforward and one less for fk_node, which is off the loop's critical path
(``--priority 0``: normal scheduling), and — with 2 cores or more, unless
``--no-pin`` — ``cpu_affinity`` (PIN: plant and fk_node on CPU 0, ik and
feedforward on CPU 1; the monitor on any).  A monitor node (own Context,
rclpy.experimental.EventsExecutor spun with finite timeouts, the same
priority) sends a target every second (±30 mm, back and forth) and records:

* achieved rate: plant steps, ik ticks and feedforward cycles per second,
  from the nodes' /diagnostics counters over the window;
* late cycles: plant timer intervals (and ik timer intervals) longer than 1.5
  control periods, in % of cycles, counted by the nodes themselves;
* plant steps on the previous step's command: no new voltages arrived in
  that period (plant_node ``steps_on_previous_command``), in % of steps;
* setpoint -> voltage latency, two ways, both from the setpoint's stamp (ik
  stamps a setpoint when it computes it) on the same system clock:
  - ``sp->V sent``: until feedforward_node has published the voltages
    computed from it (the command is on the wire), measured by the node itself
    (/diagnostics ``setpoint_to_voltage_*`` of each 0.25 s report): the median
    of the reports' medians, and the share of all cycles over one control
    period (1 ms at 1 kHz: p99 < 1 ms exactly when it is under 1 %);
  - ``sp->forces at probe``: until the monitor receives the
    ``feedforward/joint_forces`` message published right after the voltages of
    the same cycle — one DDS delivery more, the kind the voltages take to the
    plant, and the monitor's own wake-up; median / p99 over all messages;
* CPU per node: utime + stime from /proc/<pid>/stat over the window, in %
  of one core, and the monitor's own.  The monitor subscribes to one
  servo-rate topic only (raw; it reads the header stamp), so that measuring
  adds one delivery per cycle, not one per stream.

``--hosts two``: plant_node on one host, ik_node, fk_node and
feedforward_node on another (hexapod_control.tools.hosts: network
namespaces joined by a veth link, DDS over UDPv4 only, SUBNET discovery;
needs root), the monitor in the root namespace on a leg to each.  The
feedback and the voltages then cross the link (UDP, no shared memory): a
voltage that misses its plant step shows as a plant step on the previous
command; ``sp->forces at probe`` is one UDP delivery from the controller's
host.  ``--hosts one two`` runs both, one after the other, per rate.

Numbers, not a test: they depend on the machine and its load.  Defaults keep
the loop lean: joint friction off in the feedforward (``--friction`` turns
it on, ~0.2 ms per cycle) and in the plant, plant effort = K_t i / K_a, the
per-term topics every 10th cycle (the shipped default), no markers; the plant integrator is the
node's default ``frozen`` (``--integrator rk4``: the RK4 reference, ~0.5 ms
per step).
"""
from __future__ import annotations

import argparse
import gc
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
LIB = ROOT / 'install' / 'hexapod_control' / 'lib' / 'hexapod_control'
NODES = ('plant_node', 'ik_node', 'fk_node', 'feedforward_node')


# SCHED_FIFO priority of each process relative to --priority; fk_node, off the
# critical path, yields to the plant on their core, and ik_node to the
# feedforward on theirs: a setpoint then never waits behind ik_node's other
# work (its /diagnostics report, planning a new target).  The runs behind
# this choice: docs/benchmarks.md.
PRIORITY_OFFSET = {'feedforward_node': 1, 'ik_node': 0, 'plant_node': 0, 'fk_node': -1,
                   'monitor': 0}


# cpu_affinity of each node with --pin (2 cores or more): each core gets one
# timer-driven node and one that reacts to another's messages, and the
# setpoint -> voltage chain (ik -> feedforward) shares a core, as do the plant
# and its observer (warm caches, no migration; the runs behind this choice:
# docs/benchmarks.md).
PIN = {'plant_node': '0', 'fk_node': '0', 'ik_node': '1', 'feedforward_node': '1'}


def node_args(rate: float, friction: bool, integrator: str = 'frozen', priority: int = 0,
              pin: bool = False) -> dict:
    T = repr(1.0 / rate)

    def sched(n):
        prio = max(0, priority + PRIORITY_OFFSET[n]) if priority else 0
        return [f'realtime_priority:={prio}'] + ([f"cpu_affinity:='{PIN[n]}'"] if pin else [])
    common = [f'control_period:={T}', 'diagnostics_period:=0.25']
    return {
        'plant_node': common + sched('plant_node') + [
            f'integration_step:={T}', 'mode:=realtime', 'marker_period:=0.0', 'effort:=motor',
            'command_timeout:=0.1', f'integrator:={integrator}'],
        'ik_node': common + sched('ik_node'),
        'fk_node': ['diagnostics_period:=0.25'] + sched('fk_node'),
        'feedforward_node': common + sched('feedforward_node') + [
            'sync:=latest', f'enable_friction:={str(friction).lower()}'],
    }


def cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')   # utime + stime


def start(exe: str, args: list, logdir: Path, prefix=(), env=None):
    """``prefix``: a command that execs the node on another host (ip netns exec)."""
    log = open(logdir / f'{exe}.log', 'wb')
    cmd = [*prefix, str(LIB / exe), '--ros-args'] + [a for p in args for a in ('-p', p)]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            env=env), log


def stop(proc, log):
    for sig, t in ((signal.SIGINT, 5), (signal.SIGTERM, 3), (signal.SIGKILL, 3)):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(t)
        except subprocess.TimeoutExpired:
            pass
    log.close()


class Monitor:
    """Monitor node in its own Context, spun by an EventsExecutor with finite timeouts."""

    def __init__(self, model):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        from hexapod_control.contract import load_contract
        self.rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(f'bench_monitor_{os.getpid()}', context=self.ctx)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.c = c = load_contract()
        self.model = model
        self.recording = False
        self.v_lat = []
        self.n_v = 0
        self.targets = 0
        self.diag = {}                  # node name -> (stamp [ns], {key: value})
        self.ff_reports = []            # feedforward_node's reports during the window
        from hexapod_control import cdr
        from hexapod_control import conversions as cv
        self.cv = cv

        def on_forces(m):
            now = time.time_ns()
            if self.recording:
                self.v_lat.append(now - cdr.header_stamp_ns(m))
            self.n_v += 1

        def on_diag(m):
            t = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
            for st in m.status:
                name = st.name.rsplit('/', 1)[-1]
                self.diag[name] = (t, {kv.key: kv.value for kv in st.values})
                if self.recording and name == 'feedforward_node':
                    self.ff_reports.append(self.diag[name][1])

        self.node.create_subscription(c.msg_type('joint_forces'), c.name('joint_forces'), on_forces,
                                      c.qos('joint_forces'), raw=True)
        self.node.create_subscription(c.msg_type('diagnostics'), c.name('diagnostics'), on_diag,
                                      c.qos('diagnostics'))
        self.pub_target = self.node.create_publisher(c.msg_type('pose_target'), c.name('pose_target'),
                                                     c.qos('pose_target'))
        self.node.create_timer(1.0, self.send_target)

    def send_target(self):
        if not self.recording:
            return
        self.targets += 1
        dx = 0.03 if self.targets % 2 else 0.0
        q = self.model.home_pose + np.array([dx, 0.0, 0.0, 0.0, 0.0, 0.0])
        self.pub_target.publish(self.cv.pose_stamped_to_msg(q, time.time_ns(), 'world'))

    def spin(self, seconds: float):
        from rclpy.task import Future
        never = Future()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_until_future_complete(never, timeout_sec=min(0.1, end - time.monotonic()))

    def wait(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > end:
                raise TimeoutError(what)
            self.spin(0.05)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


# node -> its /diagnostics counters: cycles, late cycles, cycles on a stale command
COUNTERS = {'plant_node': ('steps', 'late_cycles', 'steps_on_previous_command'),
            'ik_node': ('ticks', 'late_ticks', None), 'feedforward_node': ('cycles', None, None)}


def counters(diag: dict) -> dict:
    """Map node -> (stamp [ns], cycles, late cycles, stale cycles) from the latest
    /diagnostics of each (0 for a counter the node does not have).
    """
    out = {}
    for node, (n_key, *keys) in COUNTERS.items():
        t, vals = diag[node]
        out[node] = (t, int(vals[n_key]), *(int(vals[k]) if k else 0 for k in keys))
    return out


def parse_variant(text: str):
    """'label:node.param:=value,node.param:=value' -> (label, {node: [param:=value]})."""
    label, _, rest = text.partition(':')
    extra = {}
    for item in filter(None, rest.split(',')):
        node, _, assign = item.partition('.')
        if node not in NODES or ':=' not in assign:
            raise argparse.ArgumentTypeError(f'{item!r}: expected node.param:=value, node in {NODES}')
        extra.setdefault(node, []).append(assign)
    return label, extra


def run_rate(rate: float, duration: float, friction: bool, logdir: Path, model,
             integrator: str = 'frozen', priority: int = 0, pin: bool = False,
             extra: dict | None = None, hosts=None) -> dict:
    """One run at ``rate``; ``extra``: {node: [param:=value]} on top of node_args;
    ``hosts`` (tools.hosts.Hosts): across two hosts.
    """
    args = node_args(rate, friction, integrator, priority, pin)
    for n, more in (extra or {}).items():
        args[n] = args[n] + more            # later -p wins
    saved = dict(os.environ)
    if hosts is not None:
        from hexapod_control.tools.hosts import ENV
        os.environ.update(ENV)          # the nodes and the monitor: SUBNET, UDPv4 only
    try:
        procs = {n: start(n, a, logdir, () if hosts is None else hosts.node_prefix(n))
                 for n, a in args.items()}
        mon = Monitor(model)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    try:
        mon.wait(lambda: mon.pub_target.get_subscription_count() > 0, 30, 'ik_node subscription')
        mon.wait(lambda: mon.n_v > 50, 30, 'feedforward flowing')
        mon.wait(lambda: all(n in mon.diag for n in COUNTERS), 10, 'diagnostics of every node')
        gc.collect()                    # as the nodes do (nodes.runner.run): the start-up heap frozen
        gc.freeze()                     # (~30 ms: before the settling, not into the window)
        mon.spin(1.0)                                           # settle after start-up
        c0 = counters(mon.diag)
        cpu0 = {n: cpu_seconds(p.pid) for n, (p, _) in procs.items()}
        cpu0['monitor'] = time.process_time()
        t0 = time.monotonic()
        load0 = os.getloadavg()[0]
        mon.recording = True
        mon.send_target()
        mon.spin(duration)
        mon.recording = False
        wall = time.monotonic() - t0
        cpu = {n: 100.0 * (cpu_seconds(p.pid) - cpu0[n]) / wall for n, (p, _) in procs.items()}
        cpu['monitor'] = 100.0 * (time.process_time() - cpu0['monitor']) / wall
        mon.spin(0.3)                                           # one more report of each node
        c1 = counters(mon.diag)
        alive = {n: p.poll() is None for n, (p, _) in procs.items()}
        # a stop in the window (a trip, the brakes) makes its rates and latencies moot
        stops = [x for x in (mon.diag.get('feedforward_node', (0, {}))[1].get('fault'),
                             mon.diag.get('plant_node', (0, {}))[1].get('stop')) if x]
        load = (load0, os.getloadavg()[0])
        sent = [(float(r['setpoint_to_voltage_p50_ms']), int(r['setpoint_to_voltage_n']),
                 int(r['setpoint_to_voltage_over_period']), float(r['setpoint_to_voltage_max_ms']))
                for r in mon.ff_reports if 'setpoint_to_voltage_n' in r]
        ffd = mon.diag.get('feedforward_node', (0, {}))[1]
        ff_timing = {k: float(ffd.get(k, 'nan')) for k in (
            'setpoint_age_mean_ms', 'setpoint_age_max_ms', 'setpoint_callback_mean_ms',
            'setpoint_callback_max_ms')}
        gcs = {n: (int(mon.diag[n][1].get('gc_collections', -1)),
                   float(mon.diag[n][1].get('gc_longest_pause_ms', 'nan')))
               for n in NODES if n in mon.diag}
    finally:
        mon.close()
        for p, log in procs.values():
            stop(p, log)
    hz, late, stale = {}, {}, {}
    for n in COUNTERS:
        dt, dn, dl, ds = ((b - a) for a, b in zip(c0[n], c1[n]))
        hz[n] = dn / (dt * 1e-9) if dt > 0 else float('nan')
        late[n] = 100.0 * dl / dn if dn > 0 else float('nan')
        stale[n] = 100.0 * ds / dn if dn > 0 else float('nan')
    lat = np.asarray(mon.v_lat, dtype=float) * 1e-6
    return {
        'rate': rate, 'wall': wall, 'hosts': 'one' if hosts is None else 'two',
        'fb_rate': hz['plant_node'], 'sp_rate': hz['ik_node'], 'v_rate': hz['feedforward_node'],
        'late_plant': late['plant_node'], 'late_ik': late['ik_node'],
        'sent_med': float(np.median([x[0] for x in sent])) if sent else float('nan'),
        'sent_over': (100.0 * sum(x[2] for x in sent) / max(1, sum(x[1] for x in sent))
                      if sent else float('nan')),
        'sent_max': max(x[3] for x in sent) if sent else float('nan'),
        'lat_med': float(np.median(lat)) if lat.size else float('nan'),
        'lat_p99': float(np.percentile(lat, 99)) if lat.size else float('nan'),
        'cpu': cpu, 'alive': alive, 'stops': stops, 'load': load, 'gc': gcs, 'ff_timing': ff_timing,
        'repeated': stale['plant_node'],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0], help='Hz')
    ap.add_argument('--duration', type=float, default=10.0, help='s per rate')
    ap.add_argument('--friction', action='store_true', help='joint friction in the feedforward')
    ap.add_argument('--integrator', choices=('frozen', 'rk4'), default='frozen',
                    help="plant_node integrator (default frozen, the node's default)")
    ap.add_argument('--priority', type=int, default=50,
                    help='SCHED_FIFO priority of the loop (nodes and monitor; 0: normal scheduling)')
    ap.add_argument('--pin', action=argparse.BooleanOptionalAction, default=(os.cpu_count() or 1) >= 2,
                    help='cpu_affinity per node (PIN: plant+fk on CPU 0, ik+feedforward on CPU 1); '
                         'default on with 2 or more CPUs')
    ap.add_argument('--variant', type=parse_variant, action='append', default=[],
                    metavar='LABEL:NODE.PARAM:=VALUE,...',
                    help='a configuration to compare (repeatable): every rate runs each variant '
                         'in turn, --repeat times, in one run (the host load then falls on all); '
                         "e.g. --variant 'terms 1:feedforward_node.terms_decimation:=1'")
    ap.add_argument('--repeat', type=int, default=1, help='rounds over the variants')
    ap.add_argument('--hosts', nargs='+', choices=('one', 'two'), default=['one'],
                    help='one: every node on this host; two: plant_node and the controller on '
                         'two hosts (network namespaces, needs root); both: one after the other')
    args = ap.parse_args(argv)
    variants = args.variant or [('', {})]
    for n in NODES:
        if not (LIB / n).is_file():
            print(f'{LIB / n} missing: run scripts/setup.sh (make setup) first', file=sys.stderr)
            return 1
    tmp = Path(tempfile.mkdtemp(prefix='hexapod_bench_'))
    os.environ['ROS_DOMAIN_ID'] = os.environ.get('HEXAPOD_BENCH_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_LOG_DIR'] = str(tmp / 'ros_log')
    from hexapod_control.loader import load_model
    from hexapod_control.process import set_realtime_priority
    model = load_model()
    if args.priority > 0:
        refused = set_realtime_priority(args.priority + PRIORITY_OFFSET['monitor'])   # the probe
        if refused:
            print(f'monitor: {refused}', file=sys.stderr)
    hosts = None
    if 'two' in args.hosts:
        # before the monitor's first participant: Fast DDS scans the interfaces once
        from hexapod_control.tools.hosts import Hosts, unavailable
        why = unavailable()
        if why:
            print(f'--hosts two: {why}', file=sys.stderr)
            return 1
        hosts = Hosts('b').up()
    rows = []
    try:
        for rate in args.rates:
            for k in range(args.repeat):
                for where in args.hosts:
                    for i, (label, extra) in enumerate(variants):
                        logdir = tmp / f'{int(rate)}Hz-{where}-{k}-{i}'
                        logdir.mkdir(parents=True)
                        r = run_rate(rate, args.duration, args.friction, logdir, model,
                                     args.integrator, args.priority, args.pin, extra,
                                     hosts if where == 'two' else None)
                        r['label'] = label
                        rows.append(r)
    finally:
        if hosts is not None:
            hosts.close()
    print(f'\nROS closed loop, real time, {args.duration:g} s per rate, {os.cpu_count()} cores, '
          f'friction in feedforward: {"on" if args.friction else "off"}, plant integrator: '
          f'{args.integrator}, SCHED_FIFO priority: {args.priority or "off"}, '
          f'CPUs: {"pinned " + str(PIN) if args.pin else "any"} (logs: {tmp})')
    hdr = (f'{"hosts":>5s} {"rate":>7s} {"plant Hz":>9s} {"ik Hz":>8s} {"ff Hz":>8s} {"late plant":>11s} '
           f'{"late ik":>8s}  {"sp->V sent med, >T":>18s}  {"sp->forces at probe":>19s}   '
           f'CPU % of a core (plant / ik / fk / ff / monitor)')
    print(hdr)
    print('-' * len(hdr))
    for r in rows:
        c = r['cpu']
        dead = [n for n, a in r['alive'].items() if not a]
        if r['label']:
            print(f'{r["label"]}:')
        print(f'{r["hosts"]:>5s} {r["rate"]:7.0f} {r["fb_rate"]:9.1f} {r["sp_rate"]:8.1f} {r["v_rate"]:8.1f} '
              f'{r["late_plant"]:10.2f}% {r["late_ik"]:7.2f}%  '
              f'{r["sent_med"]:6.3f} ms, {r["sent_over"]:5.2f}%  {r["lat_med"]:6.3f} / '
              f'{r["lat_p99"]:5.3f} ms    {c["plant_node"]:5.1f} / {c["ik_node"]:5.1f} / '
              f'{c["fk_node"]:5.1f} / {c["feedforward_node"]:5.1f} / {c["monitor"]:5.1f}'
              + (f'   DIED: {dead}' if dead else ''))
        # % of a core -> µs of CPU per control period (the nodes' timers tick at
        # the rate whether the plant steps or stands on its brakes)
        us = {n: 1e4 * c[n] / r['rate'] for n in NODES}
        stopped = (f'; the loop STOPPED (the plant stepped {r["fb_rate"] / r["rate"]:.0%} of the '
                   'periods: brakes)' if r['fb_rate'] < 0.9 * r['rate'] else '')
        print(' ' * 8 + f'CPU per period: {sum(us.values()):.0f} µs summed over the four nodes, '
              f'{us["ik_node"] + us["fk_node"] + us["feedforward_node"]:.0f} µs the controller '
              '(ik + fk + feedforward)' + stopped)
        print(' ' * 8 + f'load average {r["load"][0]:.1f} -> {r["load"][1]:.1f}; stopped in the '
              f'window: {", ".join(r["stops"]) or "no"}')
        t = r['ff_timing']
        print(' ' * 8 + f'feedforward, last 0.25 s report: setpoint stamp -> its callback '
              f'{t["setpoint_age_mean_ms"]:.3f} ms mean / {t["setpoint_age_max_ms"]:.3f} max; '
              f'callback (parse, cycle, publish) {t["setpoint_callback_mean_ms"]:.3f} / '
              f'{t["setpoint_callback_max_ms"]:.3f} ms')
        print(' ' * 8 + f"plant steps on the previous step's command (no new voltages in the "
              f'period: one period more of delay in the loop): {r["repeated"]:.2f} %')
        print(' ' * 8 + 'garbage collections since start-up (longest pause): '
              + ', '.join(f'{n.split("_")[0]} {k} ({ms:.2f} ms)' for n, (k, ms) in r['gc'].items()))
    ok = [r for r in rows if r['rate'] >= 1000 and r['late_plant'] < 1.0 and r['sent_over'] < 1.0]
    e2e = [r for r in ok if r['lat_p99'] < 1.0]
    print(f'\ntarget (1 kHz, < 1 % late cycles, setpoint->voltage p99 < 1 ms): '
          f'{"met" if ok else "NOT met"} (voltages sent); with one more delivery (forces at '
          f'the probe): {"also < 1 ms" if e2e else "p99 >= 1 ms"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
