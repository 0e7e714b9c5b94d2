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
    profile, from the program's plan."""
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
    block's N word (``N30``) where it has one, else ``L<line>``."""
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
    [m]) of a run, or None (the panel is left out).  Writes the PNG ``path``; returns its file name."""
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
           label='commanded feed (ik_node\'s plan)')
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
    ``draw(ax, i)`` plots strut i (0-based)."""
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
    from ._report import TERM_LABEL, TERM_ORDER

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
                         f'feedforward_node ({_LABEL[run]} run; cf. the paper\'s Fig. 8)',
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
                         'friction (inverse dynamics; cf. the paper\'s Fig. 10)',
                         'actuator force f [N]', draw)


def voltages_currents(summary, out: Path) -> str:
    plt = _plt()
    s = _circle_series(summary)
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for run, v in s.items():
        for i in range(6):
            kw = dict(color=_COLOR[run], lw=0.7, alpha=0.4 + 0.1 * i,
                      label=_LABEL[run] if i == 0 else None)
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
    usage (the plan), what ik_node reported and the run's tool-tip errors."""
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
