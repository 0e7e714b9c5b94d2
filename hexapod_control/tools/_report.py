"""The demo's results: figures of merit from its MCAP recording, the summary
table, summary.json and the PNG figures.

Everything is computed from what the graph published (the MCAP the
``record`` tool wrote), except two things no topic carries, which are
reconstructed and labelled as such:

* motor currents: integrated from the recorded voltages and strut rates
  through the motor's electrical equation (95), exactly discretised per
  control period (i' = a i + (1 − a)(v − K_b θ̇_m)/R, a = e^(−R T/L)), from
  the plant's holding currents at home, clipped at the current limit as the
  plant does; checked against the currents plant_node reports on
  /diagnostics at the end (``current_check_A``).
* Fig. 10 (actuator forces with and without joint friction): along the
  commanded circle with ``dynamics.inverse_dynamics(friction=True/False)``
  — the paper's own computation; when the demo ran with ``--friction`` the
  graph's feedforward (joint_forces and the friction term) is plotted too.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import _analysis as an
from ..conversions import header_stamp_ns

__all__ = ['analyse', 'write_outputs', 'table', 'read_topics']

TERM_ORDER, TERM_LABEL = an.TERM_ORDER, an.TERM_LABEL


# ------------------------------------------------------------------ reading

def read_topics(path, wanted: dict):
    """{topic: (log_times (N,) int64, [messages])} for ``wanted`` = {topic: msg class},
    read with the mcap reader and rclpy's deserialiser.
    """
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    out = {t: ([], []) for t in wanted}
    with open(path, 'rb') as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=list(wanted)):
            lt, msgs = out[channel.topic]
            lt.append(message.log_time)
            msgs.append(deserialize_message(message.data, wanted[channel.topic]))
    return {t: (np.array(lt, dtype=np.int64), m) for t, (lt, m) in out.items()}


def _poses(msgs):
    """(stamps (N,), positions (N, 3), rotations (N, 3, 3)) of PoseStamped messages."""
    from ..conversions import rotation_from_quaternion
    n = len(msgs)
    t = np.empty(n, dtype=np.int64)
    p = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    for k, m in enumerate(msgs):
        t[k] = header_stamp_ns(m)
        pp, o = m.pose.position, m.pose.orientation
        p[k] = (pp.x, pp.y, pp.z)
        R[k] = rotation_from_quaternion((o.x, o.y, o.z, o.w))
    return t, p, R


def _efforts(msgs):
    t = np.array([header_stamp_ns(m) for m in msgs], dtype=np.int64)
    e = np.array([list(m.effort) for m in msgs]).reshape(len(msgs), -1)
    return t, e


# ---------------------------------------------------------------- analysis

def reconstruct_currents(model, v, ld_pairs, i0, period):
    """Motor currents (N + 1, 6) [A] through (95) from voltages v (N, 6) held
    for one period each and strut rates at both ends of each period (N, 2, 6).
    """
    mo = model.motor
    a = math.exp(-mo.resistance * period / mo.inductance)
    k = mo.back_emf_constant * model.drive.motor_rate_per_strut_rate
    i = np.empty((len(v) + 1, 6))
    i[0] = i0
    emf = k * 0.5 * (ld_pairs[:, 0] + ld_pairs[:, 1])
    for j in range(len(v)):
        i[j + 1] = np.clip(a * i[j] + (1 - a) * (v[j] - emf[j]) / mo.resistance,
                           -mo.current_limit, mo.current_limit)
    return i


def _window(t, t0, t1):
    return (t >= t0) & (t <= t1)


def _part_reference(model, part, period):
    """The part program's plan as the report needs it: its samples on the
    servo grid (run_program.sample_plan), the tool tip in P per sample (N, 3)
    [m], and the tool-tip path in W at a tenth of the period (the contour's
    polyline: its chords sag ≤ v² T²/800 r, 0.1 nm for 4 mm arcs at 13 m/min).
    """
    from ..kinematics import rotation_zxz
    from ..toolpath import W_R_M
    from .run_program import sample_plan
    plan, setup = part['plan'], part['setup']
    sp = sample_plan(model, plan, period, part.get('drive_friction', False))
    tip_W = setup.machine_origin + sp.tip @ W_R_M.T
    tool = np.einsum('nji,nj->ni', rotation_zxz(sp.q[:, 3:]), tip_W - sp.q[:, :3])  # W_R_Pᵀ (tip − pₒ)
    t_fine = np.arange(0.0, plan.duration + period / 20, period / 10)
    path = setup.machine_origin + plan.tip(t_fine)[0] @ W_R_M.T
    return {'samples': sp, 'tool': tool, 't_fine': t_fine, 'path': path}


def analyse(mcap_path, stats_path, contract, model, circle, phases, runs, sim, period, friction,
            tick_wall, plant_diag, ff_diag, wall, settings, fraction, circles=None, plans=None,
            true_machine=None, program=None, part=None) -> dict:
    """The demo's figures from its MCAP.  circle: the commanded circle (the
    geometry and the planned profile over its window; None without the
    circle's runs); circles: {jerk_limited: circle} per feed profile; plans:
    {jerk_limited: motion.Plan} of the circle program; phases: the runs'
    windows; friction: 'off', 'compensated' or 'uncompensated'; part: the
    run 'part' ({'file', 'text', 'plan' (motion.Plan), 'setup'
    (toolpath.Setup), 'drive_friction', 'reported': [(fraction, feed [m/s],
    override)] of its motion_status}) or None.
    """
    from .. import dynamics as dyn
    from .. import plant
    from ..kinematics import rotation_zxz
    c = contract
    T = {k: c.name(k) for k in ('true_pose', 'pose_estimate', 'setpoint_cartesian', 'motor_voltages',
                                'strut_feedback', 'joint_forces')}
    full = {k: ('/' + v if not v.startswith('/') else v) for k, v in T.items()}
    terms = c.terms()
    wanted = {full[k]: c.msg_type(k) for k in T}
    for term in terms:
        wanted['/' + c.name('feedforward_terms', term=term)] = c.msg_type('feedforward_terms')
    data = read_topics(mcap_path, wanted)

    tt, pt, Rt = _poses(data[full['true_pose']][1])
    te, pe, Re = _poses(data[full['pose_estimate']][1])
    sp_msgs = data[full['setpoint_cartesian']][1]
    ts = np.array([header_stamp_ns(m) for m in sp_msgs], dtype=np.int64)
    qs = np.array([list(m.points[0].positions) for m in sp_msgs]).reshape(len(sp_msgs), 6)
    fb_msgs = data[full['strut_feedback']][1]
    tf = np.array([header_stamp_ns(m) for m in fb_msgs], dtype=np.int64)
    ldf = np.array([list(m.velocity) for m in fb_msgs]).reshape(len(fb_msgs), 6)
    v_lt, v_msgs = data[full['motor_voltages']]
    V = np.array([list(m.data) for m in v_msgs]).reshape(len(v_msgs), 6)
    tj, Fj = _efforts(data[full['joint_forces']][1])
    term_data = {term: _efforts(data['/' + c.name('feedforward_terms', term=term)][1])
                 for term in terms}

    # motor_voltages has no header: feedforward_node publishes the voltages and
    # joint_forces (stamped with the cycle's stamp: lockstep the tick, real time
    # the setpoint's) of a cycle together, so the k-th of one is the k-th of the
    # other; when the recorder lost a few (a stalled process under load), each
    # voltage is paired with the joint_forces message logged closest to it.
    # Never by the voltages' own log time: in real time that is the recorder's
    # receipt, later than the cycle's stamp by the loop's latency, and the
    # phase windows are windows of stamps.
    P = int(round(period * 1e9))
    jf_lt = np.asarray(data[full['joint_forces']][0], dtype=np.int64)
    v_lt = np.asarray(v_lt, dtype=np.int64)
    if len(tj) == len(V):
        tv = tj.copy()
    elif len(tj) and len(V):
        order = np.argsort(jf_lt, kind='stable')
        tv = tj[order][an.nearest_index(jf_lt[order], v_lt)]
    else:
        tv = v_lt
    # currents through (95): strut rates at the start and end of each voltage's period
    uf, idx = an.unique_last(tf)
    ld_u = ldf[idx]                               # (len(uf), 6): the last message of each stamp
    i0 = plant.initial_state(model, model.home_pose).i
    if sim and len(V):
        # on the period grid; a period whose voltage was not recorded holds the
        # previous one (exact when nothing was lost)
        grid = np.arange(int(tv.min()), int(tv.max()) + 1, P, dtype=np.int64)
        order = np.argsort(tv, kind='stable')
        j = np.clip(np.searchsorted(tv[order], grid, side='right') - 1, 0, len(tv) - 1)
        Vg = V[order][j]

        # strut rates at both ends of each period; a feedback message the
        # recorder missed is interpolated from its neighbours
        def ld_at(t):
            return np.stack([np.interp(t, uf, ld_u[:, k]) for k in range(6)], axis=-1)
        pairs = np.stack([ld_at(grid), ld_at(grid + P)], axis=1)
        I = reconstruct_currents(model, Vg, pairs, i0, period)[1:]
        ti = grid + P
    elif len(V) and len(uf) > 1:
        # real time: plant_node steps one period per timer tick with the newest
        # voltage it holds and then stamps the feedback (wall clock), so tick k
        # (stamp uf[k]) used the last voltage that reached it before the step
        # began — approximated by the recorder's log time before uf[k] minus
        # the mean step time (the assignment may be off by one period where
        # the latency is close to a period)
        step_ns = int(float(plant_diag.get('step_time_mean_ms') or 0.0) * 1e6)
        order = np.argsort(v_lt, kind='stable')
        j = np.searchsorted(v_lt[order], uf[1:] - step_ns, side='right') - 1
        ok = j >= 0                               # ticks before any voltage: the holding currents
        Vg = np.where(ok[:, None], V[order][np.clip(j, 0, len(V) - 1)], 0.0)
        pairs = np.stack([ld_u[:-1], ld_u[1:]], axis=1)
        first = int(np.argmax(ok)) if ok.any() else len(ok)
        I = np.full((len(ok), 6), np.nan)
        I[first:] = reconstruct_currents(model, Vg[first:], pairs[first:], i0, period)[1:]
        I = I[first:]
        ti = uf[1:][first:]
    else:
        I = np.zeros((0, 6))
        ti = np.zeros(0, dtype=np.int64)
    current_check = None
    if len(I) and 'currents_A' in plant_diag:
        try:
            reported = np.array(json.loads(plant_diag['currents_A']))
            current_check = float(np.max(np.abs(reported - I[-1])))
        except (ValueError, TypeError):
            current_check = None

    summary = {
        'description': "hexapod_control demo: the paper's tilted circle (Harib & Srinivasan 2003, "
                       '§9.1) through the ROS graph, with computed-torque feedforward and with '
                       'feedback only',
        'mode': 'lockstep' if sim else 'realtime', 'control_period_s': period,
        'friction_simulated': friction != 'off', 'friction_compensated': friction == 'compensated',
        'circle': None if circle is None else {
            'radius_m': circle.radius, 'tilt_deg': math.degrees(circle.tilt),
            'feed_m_per_min': circle.feed * 60, 'accel_m_s2': circle.accel,
            'center_m': circle.center.tolist(), 'normal': circle.normal.tolist(),
            'orientation_rad': circle.orientation.tolist(), 'turns': circle.turns,
            'fraction': fraction, 'duration_s': circle.duration,
            'duration_by_profile_s': {('jerk_limited' if k else 'trapezoidal'): c.duration
                                      for k, c in (circles or {}).items()},
            'length_m': circle.length},
        'program': program, 'true_machine': true_machine,
        'program_duration_s': {('jerk_limited' if k else 'trapezoidal'): p.duration
                               for k, p in (plans or {}).items()},
        'phases': phases, 'runs': {}, 'wall_s': wall, 'settings_file': settings.get('_source'),
        'currents_reconstructed': True, 'current_check_A': current_check,
        'plant_final': {k: plant_diag.get(k) for k in ('steps', 'commands', 'time_s',
                                                       'step_time_mean_ms', 'step_time_max_ms',
                                                       'late_cycles', 'clamped_commands')},
        'feedforward_final': {k: ff_diag.get(k) for k in ('cycles', 'clamped_cycles', 'kp', 'kd',
                                                          'ki', 'zero_outputs', 'fault',
                                                          'following_error_trips',
                                                          'following_error_max_m',
                                                          'setpoint_to_voltage_p50_ms',
                                                          'setpoint_to_voltage_p99_ms',
                                                          'setpoint_callback_mean_ms')},
        # inputs feedforward_node refused (a real-time loop that stalls makes the
        # next setpoint jump; the controller then holds the last one)
        'feedforward_rejected': {k[len('rejected.'):]: int(float(v)) for k, v in ff_diag.items()
                                 if k.startswith('rejected.')},
    }
    series = {}
    tick_wall = np.asarray(tick_wall, dtype=float).reshape(-1, 2)
    pref = _part_reference(model, part, period) if part is not None else None
    for run in runs:
        ph = {p['phase']: p for p in phases if p['run'] == run}
        if not ph:
            continue
        r0 = min(p['t0_ns'] for p in ph.values())
        r1 = max(p['t1_ns'] for p in ph.values())
        if run != 'part':
            if 'circle' not in ph:
                continue
            t0, t1 = ph['circle']['t0_ns'], ph['circle']['t1_ns']
        else:
            t0, t1 = r0, r1                   # the part program: the whole of it
        w = _window(tt, t0, t1)
        p_true = pt[w]
        s_path = None
        if run != 'part':
            contour = an.circle_distance(p_true, circle.center, circle.normal, circle.radius)
            d = p_true - circle.center
            ang = np.unwrap(np.arctan2(d @ circle.e2, d @ circle.e1)) - circle.start_angle
            tool_true = tool_sp = np.zeros(3)             # G49: the tool tip is pₒ
        else:
            # the tool tip (true pose, tool of the plan at that program time)
            # against the planned tool-tip path: r0 is program time 0
            tau = (tt[w] - r0) * 1e-9
            sp = pref['samples']
            k = np.clip(np.rint(tau / period).astype(int), 0, len(sp.t) - 1)
            tool_true = pref['tool'][k]
            p_tip = p_true + np.einsum('nij,nj->ni', Rt[w], tool_true)
            contour = an.path_distance(p_tip, tau, pref['path'], pref['t_fine'], window=0.02)
            s_path = np.asarray(sp.info['s'], float)[k]
            ang = np.zeros(len(p_true))
        # time-matched setpoint (the demo's circle is what went out on setpoint/cartesian)
        if sim:
            # lockstep: the setpoint of the same tick (same stamp)
            ia, ib = an.match_stamps(tt[w], ts)
            q_at = qs[ib]
        else:
            # real time: the plant's ticks and the setpoints' stamps are
            # different clocks' ticks: the setpoint interpolated at each true
            # pose's stamp (linear over one period: ≤ a T²/8 ≈ 0.5 µm at 1 m/s², 2 ms)
            us, js = an.unique_last(ts)
            ia = np.flatnonzero((tt[w] >= us[0]) & (tt[w] <= us[-1])) if len(us) else \
                np.zeros(0, dtype=int)
            q_at = np.stack([np.interp(tt[w][ia], us, qs[js, k]) for k in range(6)], axis=-1) \
                if len(ia) else np.zeros((0, 6))
        R_sp = rotation_zxz(q_at[:, 3:])
        if run == 'part':
            # tool tips: the true one and the setpoint's, with the same tool
            tool_sp = tool_true[ia]
            track = np.linalg.norm(p_tip[ia] - q_at[:, :3]
                                   - np.einsum('nij,nj->ni', R_sp, tool_sp), axis=1)
        else:
            track = np.linalg.norm(p_true[ia] - q_at[:, :3], axis=1)
        ori = an.rotation_angle(Rt[w][ia], R_sp)
        # FK estimate vs truth over the circle
        we = _window(te, t0, t1)
        ja, jb = an.match_stamps(te[we], tt)
        fk_pos = np.linalg.norm(pe[we][ja] - pt[jb], axis=1)
        fk_ang = an.rotation_angle(Re[we][ja], Rt[jb])
        wv = _window(tv, t0, t1 - 1)
        wi = _window(ti, t0, t1)
        run_out = {
            'circle_window_s': [t0 * 1e-9, t1 * 1e-9],
            'contour_error_um': _um(an.stats(contour)),
            'tracking_error_um': _um(an.stats(track)),
            'orientation_error_arcsec': _scale(an.stats(ori), 180 / math.pi * 3600),
            'fk_position_error_um': _um(an.stats(fk_pos)),
            'fk_orientation_error_arcsec': _scale(an.stats(fk_ang), 180 / math.pi * 3600),
            'peak_voltage_V': an.peak_abs(V[wv]),
            'peak_current_A': an.peak_abs(I[wi]),
            'peak_feedforward_N': {},
            'samples': int(w.sum()),
        }
        for term, (tT, eT) in term_data.items():
            run_out['peak_feedforward_N'][term] = an.peak_abs(eT[_window(tT, t0, t1)])
        # the loop: ticks per wall second over the whole run, and ticks slower than real time
        ticks = (r1 - r0) / P
        # wall time between the run's first and last tick (tick_wall: (t [ns], monotonic [s]))
        sel = (tick_wall[:, 0] >= r0) & (tick_wall[:, 0] <= r1) if len(tick_wall) else np.zeros(0, bool)
        wall_run = (float(tick_wall[sel][-1, 1] - tick_wall[sel][0, 1]) if sel.sum() > 1
                    else sum(p['wall_s'] for p in ph.values()))
        run_out['loop'] = {
            'ticks': int(round(ticks)), 'wall_s': wall_run,
            'rate_hz': ticks / wall_run if wall_run > 0 else None,
            'real_time_factor': ticks * period / wall_run if wall_run > 0 else None,
        }
        if sim:
            # lockstep: one setpoint per tick; a tick missing (ik_node missed a
            # best-effort /clock tick under load, and its setpoint stepped two
            # periods along the path) breaks the tick-for-tick determinism
            run_out['loop']['setpoint_ticks_skipped'] = an.skipped_ticks(
                ts[(ts >= r0) & (ts <= r1)], P)
        if sim and sel.sum() > 2:
            tw = tick_wall[sel]
            dt = np.diff(tw[:, 1]) / np.maximum(1.0, np.diff(tw[:, 0]) / P)
            run_out['loop']['ticks_slower_than_period'] = int(np.sum(dt > period))
            run_out['loop']['tick_wall_ms'] = {'median': float(np.median(dt) * 1e3),
                                               'p99': float(np.percentile(dt, 99) * 1e3),
                                               'max': float(dt.max() * 1e3)}
            run_out['loop']['late_cycles'] = 0
            run_out['loop']['late_cycles_note'] = ('lockstep: the loop waits for every command, '
                                                   'so no cycle is late; ticks_slower_than_period '
                                                   'counts the ticks that took longer than 1 ms '
                                                   'of wall time')
        elif not sim:
            # real time: the plant's own ticks (feedback stamps, on its
            # simulated clock, which keeps the wall clock's pace: a late tick
            # steps the periods it missed on the held voltage, and they have
            # no feedback): achieved feedback rate and late cycles (an
            # interval > 1.5 periods, plant_node's definition)
            tk = uf[(uf >= r0) & (uf <= r1)]
            if len(tk) > 2:
                span = float(tk[-1] - tk[0]) * 1e-9
                gaps = np.diff(tk)
                run_out['loop'].update({
                    'ticks': int(len(tk)), 'wall_s': span,
                    'rate_hz': (len(tk) - 1) / span if span > 0 else None,
                    'real_time_factor': 1.0,
                    'periods_without_feedback': int(round(span / period)) - (len(tk) - 1),
                    'late_cycles': int(np.sum(gaps > 1.5 * P)),
                    'tick_interval_ms': {'median': float(np.median(gaps) * 1e-6),
                                         'p99': float(np.percentile(gaps, 99) * 1e-6),
                                         'max': float(gaps.max() * 1e-6)},
                    'late_cycles_note': 'plant ticks (feedback stamps) more than 1.5 periods '
                                        'apart within the run (the plant stepped the missed '
                                        'periods on the held voltage); plant_final.late_cycles '
                                        'counts the whole recording'})
            else:
                run_out['loop']['late_cycles'] = None
        else:
            lc = plant_diag.get('late_cycles')
            run_out['loop']['late_cycles'] = int(float(lc)) if lc is not None else None
        summary['runs'][run] = run_out
        series[run] = {'angle': ang, 'contour': contour, 'p_true': p_true, 's': s_path,
                       'track': track, 'track_index': ia,
                       't_terms': {term: (tT[_window(tT, t0, t1)] - t0) * 1e-9
                                   for term, (tT, _e) in term_data.items()},
                       'terms': {term: eT[_window(tT, t0, t1)] for term, (tT, eT) in term_data.items()},
                       'tv': (tv[wv] - t0) * 1e-9, 'V': V[wv], 'ti': (ti[wi] - t0) * 1e-9,
                       'I': I[wi], 'tj': (tj[_window(tj, t0, t1)] - t0) * 1e-9,
                       'Fj': Fj[_window(tj, t0, t1)]}
    rs = summary['runs']
    if 'feedforward' in rs and 'feedback_only' in rs:
        a = rs['feedforward']['contour_error_um']['rms']
        b = rs['feedback_only']['contour_error_um']['rms']
        summary['contour_rms_ratio_feedback_over_feedforward'] = b / a if a else None
    # Fig. 10: inverse dynamics along the commanded circle (or program), with and without friction
    ref = circle if circle is not None else part['plan']
    tc = np.arange(0.0, ref.duration, 0.005)
    q, qd, qdd = ref.sample(tc)
    f_fr = dyn.inverse_dynamics(model, q, qd, qdd, friction=True).strut_forces
    f_no = dyn.inverse_dynamics(model, q, qd, qdd, friction=False).strut_forces
    summary['fig10'] = {'peak_force_with_friction_N': np.abs(f_fr).max(0).tolist(),
                        'peak_force_without_friction_N': np.abs(f_no).max(0).tolist(),
                        'peak_friction_contribution_N': np.abs(f_fr - f_no).max(0).tolist(),
                        'friction_coefficient': model.friction.coefficient}
    if part is not None:
        sp = pref['samples']
        rep_ = sp.drive
        summary['part'] = {
            'program': part['file'], 'lines': part['text'].count('\n') + 1,
            'duration_s': float(part['plan'].duration), 'length_m': float(part['plan'].length),
            'peak_feed_mm_min': float(np.max(sp.info['feed']) * 60e3),
            'peak_strut_speed_usage': float(np.nanmax(sp.speed_usage)),
            'peak_strut_acceleration_usage': float(np.nanmax(sp.accel_usage)),
            'current_margin': np.asarray(rep_.current_margin).tolist(),
            'voltage_margin': np.asarray(rep_.voltage_margin).tolist(),
            'note': 'contour error: distance of the true tool tip from the planned tool-tip '
                    'path (the G64 blends included); tracking error: from the setpoint of the '
                    "same tick; limits' usage from the plan (run_program --dry-run)"}
        summary['_part'] = {**part, 'samples': sp}
    summary['_series'] = series
    summary['_model'] = model
    if plans:
        summary['_plans'] = plans
    summary['_fig10'] = (tc, f_fr, f_no)
    # the recording
    try:
        with open(stats_path, encoding='utf-8') as f:
            summary['mcap'] = {'file': Path(mcap_path).name, **json.load(f)}
        summary['mcap']['file'] = Path(mcap_path).name
    except OSError:
        summary['mcap'] = {'file': Path(mcap_path).name, 'counts': None}
    summary['mcap']['unique_feedback_stamps'] = int(len(np.unique(tf)))
    try:
        # control cycles the recorder missed (it cannot slow the lockstep loop
        # down: a recorder starved of CPU for tens of ms loses messages)
        summary['mcap']['cycles_not_recorded'] = max(0, int(plant_diag.get('commands')) - len(V))
    except (TypeError, ValueError):
        summary['mcap']['cycles_not_recorded'] = None
    return summary


def _um(s):
    return _scale(s, 1e6)


def _scale(s, k):
    return {key: (val * k if isinstance(val, float) else val) for key, val in s.items()}


# ------------------------------------------------------------------ output

def _fmt(x, spec='.2f'):
    return '—' if x is None else format(x, spec)


def table(summary: dict) -> str:
    rs = summary['runs']
    runs = [r for r in ('feedforward', 'feedback_only', 'trapezoidal', 'part') if r in rs]
    label = {'feedforward': 'feedforward', 'feedback_only': 'feedback only',
             'trapezoidal': 'ff trapezoidal', 'part': 'part (ff)'}
    c = summary['circle']
    part = summary.get('part')
    plant = f', plant {summary["true_machine"]}' if summary.get('true_machine') else ''
    fr = ('simulated, not compensated' if not summary.get('friction_compensated', True) else
          'simulated and compensated') if summary['friction_simulated'] else 'off'
    what = []
    if c is not None:
        what.append(f'circle r = {c["radius_m"]} m, tilt {c["tilt_deg"]:.0f}°, '
                    f'{c["feed_m_per_min"]:g} m/min, {c["turns"]:g} turn(s) ({c["duration_s"]:.2f} s)')
    if part is not None:
        what.append(f'part {part["program"]} ({part["duration_s"]:.2f} s)')
    lines = [f'Summary: {"; ".join(what)}, {summary["mode"]}, friction {fr}{plant}']
    w = 26
    lines.append(f'{"":<34}' + ''.join(f'{label[r]:>{w}}' for r in runs))

    def row(name, fn):
        lines.append(f'{name:<34}' + ''.join(f'{fn(rs[r]):>{w}}' for r in runs))
    row('contour error RMS / max [µm]', lambda r: f'{_fmt(r["contour_error_um"]["rms"])} / '
                                                  f'{_fmt(r["contour_error_um"]["max"])}')
    row('tracking error RMS / max [µm]', lambda r: f'{_fmt(r["tracking_error_um"]["rms"])} / '
                                                   f'{_fmt(r["tracking_error_um"]["max"])}')
    row('orientation error max [arcsec]', lambda r: _fmt(r['orientation_error_arcsec']['max']))
    row('FK estimate error RMS / max [µm]', lambda r: f'{_fmt(r["fk_position_error_um"]["rms"], ".4f")} / '
                                                      f'{_fmt(r["fk_position_error_um"]["max"], ".4f")}')
    row('loop rate [Hz] (x real time)', lambda r: f'{_fmt(r["loop"]["rate_hz"], ".0f")} '
                                                  f'({_fmt(r["loop"]["real_time_factor"], ".2f")})')
    row('late cycles', lambda r: str(r['loop'].get('late_cycles')))
    if 'contour_rms_ratio_feedback_over_feedforward' in summary:
        lines.append(f'{"contour RMS ratio fb-only / ff":<34}'
                     f'{_fmt(summary["contour_rms_ratio_feedback_over_feedforward"], ".1f"):>{w}}')
    lines.append('')
    lines.append(f'{"per strut (peak |x|)":<34}' + ''.join(f'{f"s{i}":>9}' for i in range(1, 7)))

    def srow(name, vals, spec='.1f'):
        lines.append(f'{name:<34}' + (''.join(f'{v:>9{spec}}' for v in vals) if vals else '  —'))
    for r in runs:
        srow(f'voltage [V], {label[r]}', rs[r]['peak_voltage_V'], '.2f')
    for r in runs:
        srow(f'current [A], {label[r]}', rs[r]['peak_current_A'], '.2f')
    if 'feedforward' in rs:
        for term in TERM_ORDER:
            if term == 'friction' and not summary.get('friction_compensated'):
                lines.append(f'{"ff friction [N]":<34}  off (' + (
                    'not compensated' if summary['friction_simulated'] else
                    'no friction simulated') + ': see *)')
            elif term in rs['feedforward']['peak_feedforward_N']:
                srow(f'ff {TERM_LABEL[term]} [N]', rs['feedforward']['peak_feedforward_N'][term])
    f10 = summary.get('fig10')
    if f10:
        srow('friction in actuator force [N] *', f10['peak_friction_contribution_N'], '.2f')
        lines.append(f'* inverse dynamics along the commanded {"circle" if c is not None else "part"}, '
                     f'μ = {f10["friction_coefficient"]} (Fig. 10); currents reconstructed through (95)')
    if part is not None:
        lines.append(f'part: contour error of the tool tip from the planned path; the plan '
                     f'uses at most {100 * part["peak_strut_speed_usage"]:.0f} % of strut_speed, '
                     f'{100 * part["peak_strut_acceleration_usage"]:.0f} % of strut_acceleration, '
                     f'{100 * max(part["current_margin"]):.0f} % of the current and '
                     f'{100 * max(part["voltage_margin"]):.0f} % of the voltage limit '
                     f'(part_feed.png)')
    jumps = (summary.get('feedforward_rejected') or {}).get('setpoint_cartesian.SETPOINT_JUMP')
    if jumps:
        lines.append(f'! feedforward_node refused {jumps} setpoints as jumps and held the last '
                     'accepted one: the real-time loop stalled (see late cycles); the figures '
                     'above are of a machine that stopped, not of the circle.  Use the lockstep '
                     'mode (the default) on a machine that cannot keep the servo rate')
    skipped = {r: rs[r]['loop'].get('setpoint_ticks_skipped') for r in runs}
    if any(skipped.values()):
        lines.append('! setpoint ticks missing (ik_node missed /clock ticks under load; the '
                     'setpoint stepped on, the run is not tick-for-tick the deterministic one): '
                     + ', '.join(f'{label[r]} {n}' for r, n in skipped.items() if n))
    lost = (summary.get('mcap') or {}).get('cycles_not_recorded')
    if lost:
        lines.append(f'! the recorder missed {lost} control cycles (starved of CPU): figures from '
                     'the MCAP have gaps there, currents hold the last recorded voltage')
    return '\n'.join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items() if not str(k).startswith('_')}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_outputs(summary: dict, out: Path, plots: bool = True):
    out = Path(out)
    files = []
    if plots:
        from . import _plots
        files += _plots.all_figures(summary, out)
    summary['files'] = sorted(set(files + ['summary.json', summary['mcap']['file'], 'logs/']))
    with open(out / 'summary.json', 'w', encoding='utf-8') as f:
        json.dump(_jsonable(summary), f, indent=1)
    return summary['files']
