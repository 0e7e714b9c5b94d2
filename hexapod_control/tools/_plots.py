"""PNG figures of the demo (matplotlib, Agg backend; headless)."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

__all__ = ['all_figures', 'program_figure', 'line_labels']

_LABEL = {'feedforward': 'computed-torque feedforward', 'feedback_only': 'feedback only',
          'trapezoidal': 'feedforward, trapezoidal profile', 'part': 'the part (feedforward)'}
_COLOR = {'feedforward': 'tab:blue', 'feedback_only': 'tab:red', 'trapezoidal': 'tab:green',
          'part': 'tab:purple'}


def _circle_series(summary) -> dict:
    """The series of the circle's runs, or the part's when there are none."""
    s = summary['_series']
    return {k: v for k, v in s.items() if k != 'part'} or s


def _plt():
    os.environ.setdefault('MPLBACKEND', 'Agg')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def path_figure(summary, out: Path) -> str:
    plt = _plt()
    s = {k: v for k, v in summary['_series'].items() if k != 'part'}
    c = summary['circle']
    center = np.array(c['center_m'])
    tilt = math.radians(c['tilt_deg'])
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    r = c['radius_m']
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 5.5))
    th = np.linspace(0, 2 * math.pi, 721)
    a1.plot(r * np.cos(th), r * np.sin(th), 'k-', lw=0.8, label='commanded circle')
    worst = max((float(np.max(v['contour'])) for v in s.values() if len(v['contour'])), default=0)
    mag = 0.05 * r / worst if worst > 0 else 1.0
    for run, v in s.items():
        d = v['p_true'] - center
        u, w = d @ e1, d @ e2
        rho = np.hypot(u, w)
        k = np.where(rho > 0, (r + (rho - r) * mag) / np.where(rho > 0, rho, 1), 1.0)
        a1.plot(u * k, w * k, color=_COLOR[run], lw=1.2,
                label=f'true path, {_LABEL[run]} (radial error ×{mag:.3g})')
    a1.set_aspect('equal')
    a1.set_xlabel('along X [m]')
    a1.set_ylabel(f'along the tilted axis (Z rotated {c["tilt_deg"]:.0f}° about X) [m]')
    a1.set_title('Path in the plane of the circle')
    a1.legend(fontsize=8, loc='lower left')
    for run, v in s.items():
        a2.semilogy(np.degrees(v['angle']), np.maximum(v['contour'] * 1e6, 1e-4), color=_COLOR[run],
                    lw=1.0, label=f'{_LABEL[run]}: RMS '
                    f'{summary["runs"][run]["contour_error_um"]["rms"]:.3g} µm')
    a2.set_xlabel('angle along the circle [deg]')
    a2.set_ylabel('contour error [µm]')
    a2.set_title('Contour error: distance of the true position from the circle')
    a2.grid(True, which='both', alpha=0.3)
    a2.legend(fontsize=8)
    return _save(fig, out, 'path.png', f'Tilted circle r = {r} m, {c["feed_m_per_min"]:g} m/min, '
                 f'as a part program ({summary["mode"]})')


def feed_figure(summary, out: Path) -> str:
    """Commanded feed along the path and the strut limits' usage, per feed
    profile, from the program's plan.
    """
    plt = _plt()
    plans = summary['_plans']
    model = summary.get('_model')
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for jl, plan in sorted(plans.items(), reverse=True):
        name = 'jerk-limited' if jl else 'trapezoidal'
        t = np.arange(0.0, plan.duration, 0.002)
        info = plan.sample_info(t)
        s_mm = np.asarray(info['s'], float) * 1e3
        a1.plot(s_mm, np.asarray(info['feed'], float) * 60e3, lw=1.0, label=name)
        if model is not None:
            from .. import kinematics as kin
            q, qd, _ = plan.sample(t)
            ld = np.abs(kin.strut_rates(model, q, qd)).max(axis=-1)
            lim = getattr(model.limits, 'strut_speed', None) or 1.0
            a2.plot(s_mm, ld / lim, lw=0.8, label=f'{name}: fastest strut / strut_speed')
    a1.set_ylabel('commanded feed [mm/min]')
    a2.set_ylabel('strut speed usage')
    a2.set_xlabel('path length [mm]')
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, out, 'feed_along_path.png', 'Commanded feed along the path (the plan)')


def line_labels(text: str) -> dict:
    """{text line (1-based, as the plan and motion_status count): label}: the
    block's N word (``N30``) where it has one, else ``L<line>``.
    """
    import re
    out = {}
    for k, ln in enumerate(text.splitlines(), 1):
        m = re.match(r'\s*[Nn](\d+)', ln)
        out[k] = f'N{m.group(1)}' if m else f'L{k}'
    return out


def program_figure(path, samples, model, text: str, title: str, override: float = 1.0,
                   reported=None, measured=None) -> str:
    """Commanded feed along the path and the limits' usage of a planned program.

    samples: ``run_program.sample_plan`` of the plan; text: the program (its
    line numbers marked along the path); override: the feed override the
    program ran at (F × override is drawn); reported: (s [m], feed [m/s])
    arrays of what ik_node reported on motion_status, or None; measured:
    (s [m], contour error [m], tracking error [m], s of the tracking samples
    [m]) of a run, or None (the panel is left out).  Writes the PNG ``path``; returns its file name.
    """
    plt = _plt()
    info = samples.info
    s = np.asarray(info['s'], float) * 1e3
    n = 4 if measured is not None else 3
    fig, ax = plt.subplots(n, 1, figsize=(12, 2.6 * n + 1), sharex=True)
    a = ax[0]
    F = np.asarray(info['feed_programmed'], float) * override * 60e3
    a.plot(s, np.where(np.isfinite(F), F, np.nan), 'k--', lw=0.8,
           label=f'programmed F × override ({override:g}); G0: feed_max')
    a.plot(s, np.asarray(info['feed'], float) * 60e3, 'tab:blue', lw=1.2,
           label="commanded feed (ik_node's plan)")
    if reported is not None and len(reported[0]):
        a.plot(np.asarray(reported[0]) * 1e3, np.asarray(reported[1]) * 60e3, '.', color='tab:orange',
               ms=3, label='feed on motion_status (the run)')
    a.set_ylabel('tool-tip feed [mm/min]')
    top = np.nanmax(np.asarray(info['feed'], float)) * 60e3 * 1.4 if len(s) else 1.0
    a.set_ylim(0, top)
    lines = np.asarray(info['line'], int)
    labels = line_labels(text)
    first = np.flatnonzero(np.r_[True, lines[1:] != lines[:-1]])
    for k in first:
        for x in ax:
            x.axvline(s[k], color='0.6', lw=0.5, ls=':')
        a.text(s[k], top, ' ' + labels.get(int(lines[k]), str(lines[k])), rotation=90, va='top',
               ha='left', fontsize=7, color='0.3')
    a.set_title('feed along the path (dotted: where each program line starts)', fontsize=9)
    lim = model.limits
    ax[1].plot(s, samples.speed_usage, lw=0.9,
               label=f'strut speed / strut_speed ({lim.strut_speed:g} m/s)')
    ax[1].plot(s, samples.accel_usage, lw=0.9,
               label=f'strut acceleration / strut_acceleration ({lim.strut_acceleration:g} m/s²)')
    ax[1].set_ylabel('strut limits used\n(worst strut)')
    mo = model.motor
    ax[2].plot(s, samples.current_usage, lw=0.9, label=f'current / {mo.current_limit:g} A')
    ax[2].plot(s, samples.voltage_usage, lw=0.9, label=f'voltage / {mo.voltage_limit:g} V')
    ax[2].set_ylabel('drive limits used\n(feedforward, worst strut)')
    for x in ax[1:3]:
        x.axhline(1.0, color='r', lw=0.8)
        x.set_ylim(0, 1.1)
    if measured is not None:
        ms, ce, te, mt = (np.asarray(v, float) for v in measured)
        ax[3].semilogy(mt * 1e3, np.maximum(te * 1e6, 1e-4), color='tab:gray', lw=0.7,
                       label='tracking error (from the setpoint of the same tick)')
        ax[3].semilogy(ms * 1e3, np.maximum(ce * 1e6, 1e-4), color='tab:blue', lw=0.9,
                       label='contour error (from the planned path)')
        ax[3].set_ylabel('tool-tip error [µm]')
    ax[-1].set_xlabel('path length of the tool tip [mm]')
    for x in ax:
        x.grid(True, alpha=0.3)
        x.legend(fontsize=7, loc='upper center', bbox_to_anchor=(0.5, 0.84 if x is a else 1.0))
    return _save(fig, Path(path).parent, Path(path).name, title)


def _save(fig, out: Path, name: str, title: str) -> str:
    plt = _plt()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _strut_panels(out: Path, name: str, title: str, ylabel: str, draw) -> str:
    """Six panels (2 x 3), one per strut, time on the circle along x;
    ``draw(ax, i)`` plots strut i (0-based).
    """
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    for i, ax in enumerate(axes.flat):
        draw(ax, i)
        ax.set_title(f'strut {i + 1}')
        ax.grid(True, alpha=0.3)
        if i % 3 == 0:
            ax.set_ylabel(ylabel)
        if i >= 3:
            ax.set_xlabel('time on the circle [s]')
    if axes.flat[0].get_legend_handles_labels()[0]:
        axes.flat[0].legend(fontsize=7)
    return _save(fig, out, name, title)


def fig8(summary, out: Path) -> str:
    s = _circle_series(summary)
    run = 'feedforward' if 'feedforward' in s else next(iter(s))
    v = s[run]
    from ._analysis import TERM_LABEL, TERM_ORDER

    def draw(ax, i):
        total = None
        for term in TERM_ORDER:
            if term not in v['terms'] or not len(v['terms'][term]):
                continue
            e = v['terms'][term][:, i]
            ax.plot(v['t_terms'][term], e, lw=1.0, label=TERM_LABEL[term])
            total = e if total is None else total + e if len(total) == len(e) else total
        if total is not None:
            t0 = next(iter(v['t_terms'].values()))
            ax.plot(t0[:len(total)], total, 'k--', lw=0.8, label='sum (motor torque / K_a)')
    return _strut_panels(out, 'fig8_feedforward_terms.png',
                         f'Feedforward terms per strut along the circle, as published by '
                         f"feedforward_node ({_LABEL[run]} run; cf. the paper's Fig. 8)",
                         'motor-side force [N]', draw)


def fig10(summary, out: Path) -> str:
    tc, f_fr, f_no = summary['_fig10']
    mu = summary['fig10']['friction_coefficient']
    s = summary['_series'].get('feedforward')

    def draw(ax, i):
        ax.plot(tc, f_no[:, i], 'k-', lw=1.0, label='without joint friction')
        ax.plot(tc, f_fr[:, i], 'r--', lw=1.0, label=f'with joint friction (μ = {mu})')
        if summary.get('friction_compensated') and s is not None and len(s['Fj']):
            ax.plot(s['tj'], s['Fj'][:, i], color='tab:orange', lw=0.6, alpha=0.7,
                    label='feedforward_node joint_forces')
    return _strut_panels(out, 'fig10_friction.png',
                         'Actuator forces along the commanded circle with and without joint '
                         "friction (inverse dynamics; cf. the paper's Fig. 10)",
                         'actuator force f [N]', draw)


def voltages_currents(summary, out: Path) -> str:
    plt = _plt()
    s = _circle_series(summary)
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for run, v in s.items():
        for i in range(6):
            kw = {'color': _COLOR[run], 'lw': 0.7, 'alpha': 0.4 + 0.1 * i,
                  'label': _LABEL[run] if i == 0 else None}
            if len(v['V']):
                axes[0].plot(v['tv'], v['V'][:, i], **kw)
            if len(v['I']):
                axes[1].plot(v['ti'], v['I'][:, i], **kw)
    axes[0].set_ylabel('motor voltage [V]')
    axes[1].set_ylabel('motor current [A] (through (95))')
    axes[1].set_xlabel('time on the circle [s]')
    for a in axes:
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    return _save(fig, out, 'voltages_currents.png',
                 'Motor voltages and currents of the six struts along the circle')


def part_figure(summary, out: Path) -> str:
    """part_feed.png: the part program's feed along the path and its limits'
    usage (the plan), what ik_node reported and the run's tool-tip errors.
    """
    part = summary['_part']
    sp = part['samples']
    s_total = float(np.asarray(sp.info['s'], float)[-1])
    rep = np.asarray(part.get('reported') or [], float).reshape(-1, 3)
    rep = rep[np.all(np.isfinite(rep), axis=1)]
    overrides = np.unique(rep[:, 2]) if len(rep) else np.array([1.0])
    v = summary['_series'].get('part')
    measured = None
    if v is not None and v['s'] is not None and len(v['contour']):
        measured = (v['s'], v['contour'], v['track'], v['s'][v['track_index']])
    r = summary['runs'].get('part', {})
    ce = (r.get('contour_error_um') or {})
    title = (f'{Path(part["file"]).name}: {part["plan"].duration:.2f} s, '
             f'{part["plan"].length * 1e3:.0f} mm of tool-tip path ({summary["mode"]})')
    if ce.get('rms') is not None:
        title += f'; contour error {ce["rms"]:.3g} µm RMS, {ce["max"]:.3g} µm max'
    return program_figure(Path(out) / 'part_feed.png', sp, summary['_model'], part['text'], title,
                          override=float(overrides[0]) if len(overrides) == 1 else 1.0,
                          reported=(rep[:, 0] * s_total, rep[:, 1]), measured=measured)


def all_figures(summary, out: Path):
    out = Path(out)
    files = []
    if summary.get('_series'):
        if summary.get('circle') is not None:
            files.append(path_figure(summary, out))
        files += [fig8(summary, out), voltages_currents(summary, out)]
    if summary.get('_plans'):
        files.append(feed_figure(summary, out))
    if summary.get('_part'):
        files.append(part_figure(summary, out))
    files.append(fig10(summary, out))
    return files


def frames_figure(path, model, setup) -> str:
    """The frames of the README's Conventions table, drawn from the machine
    and setup files: the machine at home seen from the side and from above —
    W (Y up), the G-code machine frame M (Z up) at its origin, the platform
    frame P, the G54 work frame (the paper's circle plane, tilted) and the
    tip of tool 2.  Written to ``path`` (PNG); returns it.
    """
    from .. import kinematics as kin
    from ..toolpath import W_R_M, rotation_abc
    plt = _plt()
    q = model.home_pose
    ip = kin.inverse_position(model, q)
    a_w, b_w = np.asarray(ip.a), np.asarray(model.base_points)
    R_P = kin.rotation_zxz(q[3:])
    o_M = np.asarray(setup.machine_origin, float)
    g54_p, g54_abc = setup.work_offsets.get(1, (np.zeros(3), np.zeros(3)))
    o_G = o_M + W_R_M @ np.asarray(g54_p, float)
    R_G = W_R_M @ rotation_abc(np.asarray(g54_abc, float))
    tool = np.asarray(setup.tools.get(2, np.zeros(3)), float)
    tip = q[:3] + R_P @ tool
    frames = [('W', np.zeros(3), np.eye(3), 'k', 0.45), ('M', o_M, W_R_M, 'tab:blue', 0.35),
              ('P', q[:3], R_P, 'tab:green', 0.25), ('G54', o_G, R_G, 'tab:red', 0.3)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), gridspec_kw={'width_ratios': [1, 1.4]})
    views = ((2, 1, 'Z_W [m]', 'Y_W [m]', 'the machine, side view (along −X_W)', None),
             (2, 1, 'Z_W [m]', 'Y_W [m]', 'around the platform', (-0.55, 0.75, -0.3, 0.85)))
    for ax, (i, j, xl, yl, title, box) in zip(axes, views):
        for k in range(6):
            ax.plot([b_w[k, i], a_w[k, i]], [b_w[k, j], a_w[k, j]], color='0.6', lw=1.5)
        ax.plot(*np.append(b_w, b_w[:1], 0)[:, [i, j]].T, color='0.3', lw=1)
        ax.plot(*np.append(a_w, a_w[:1], 0)[:, [i, j]].T, color='tab:green', lw=1)
        for name, o, R, c, L in frames:
            for axis, lab in enumerate('xyz'):
                d = R[:, axis] * L
                if abs(d[i]) + abs(d[j]) < 1e-9:
                    continue
                ax.annotate('', xy=(o[i] + d[i], o[j] + d[j]), xytext=(o[i], o[j]),
                            arrowprops={'arrowstyle': '->', 'color': c, 'lw': 1.6})
                ax.text(o[i] + 1.1 * d[i], o[j] + 1.1 * d[j], f'{lab}$_{{{name}}}$', color=c,
                        fontsize=9, ha='center', va='center')
        ax.plot([q[i], tip[i]], [q[j], tip[j]], color='tab:purple', lw=2)
        ax.plot(tip[i], tip[j], 'o', color='tab:purple')
        ax.text(tip[i], tip[j], '  tool 2 tip', color='tab:purple', fontsize=8, va='center')
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title, fontsize=10)
        if box is not None:
            ax.set_xlim(box[0], box[1])
            ax.set_ylim(box[2], box[3])
        ax.set_aspect('equal')
        ax.grid(alpha=0.3)
    fig.suptitle('Frames at the home pose: W (Y up), G-code machine frame M (Z up, origin '
                 'machine_origin), platform P, work frame G54 (tilted 30° about X_M), tool 2;\n'
                 'X_W = X_M = x_P point at the viewer', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)
