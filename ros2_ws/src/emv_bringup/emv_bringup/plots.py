"""Figures of a run (matplotlib, Agg): the learning curve (seed 000 Figs. 10,
11, 17), selected cycles (Figs. 9, 12, 15, 16) and the impact-velocity
histogram (seed 001 Figs. 11, 12); the scorecard's landings."""

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from emv_common.schema import EVENT_RECORD  # noqa: E402

__all__ = ['plot_all', 'plot_cycles', 'plot_histogram', 'plot_learning_curve', 'plot_scorecard']

S = EVENT_RECORD.samples


def plot_learning_curve(summary, path):
    """|impact velocity| and travel time vs cycle, one marker per direction."""
    fig, (ax_v, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
    for event, marker in (('open', 'o'), ('close', 's')):
        cs = [c for c in summary['cycles'] if c['event'] == event]
        ax_v.semilogy([c['cycle'] for c in cs if c['contact_velocity'] is not None],
                      [max(abs(c['contact_velocity']), 1e-4) for c in cs
                       if c['contact_velocity'] is not None], marker, ls='-', label=event)
        ax_t.plot([c['cycle'] for c in cs if c['travel_time'] is not None],
                  [c['travel_time'] * 1e3 for c in cs if c['travel_time'] is not None],
                  marker, ls='-', label=event)
        misses = [c['cycle'] for c in cs if not c['landed']]
        if misses:
            ax_v.plot(misses, [1.0] * len(misses), 'rx', label=f'{event} miss')
    ax_v.axhline(0.1, color='k', ls='--', lw=0.8, label='0.1 m/s')
    ax_v.set_ylabel('|impact velocity| (m/s)')
    ax_t.set_ylabel('travel time (ms)')
    ax_t.set_xlabel('cycle')
    ax_v.legend(fontsize=8)
    ax_v.set_title(f"{summary['controller']} on {summary['model']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cycles(records, cycles, path):
    """Position, desired and reference trajectory, and coil voltage of ``cycles``."""
    fig, (ax_y, ax_u) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    chosen = [(h, rows) for h, rows in records if int(h[0]) in cycles]
    for header, rows in chosen:
        t = [(r[S.i_t] - rows[0][S.i_t]) * 1e3 for r in rows]
        line, = ax_y.plot(t, [r[S.i_y] * 1e3 for r in rows], label=f'cycle {int(header[0])}')
        ax_y.plot(t, [r[S.i_y_d] * 1e3 if math.isfinite(r[S.i_y_d]) else math.nan for r in rows],
                  '--', color=line.get_color(), lw=0.8)
        ax_y.plot(t, [r[S.i_y_r] * 1e3 for r in rows], ':', color=line.get_color(), lw=0.8)
        catching = S.i_u_l if header[1] < 0 else S.i_u_u
        ax_u.plot(t, [r[catching] for r in rows], color=line.get_color())
    ax_y.set_ylabel('y (mm): measured -, desired --, reference :')
    ax_u.set_ylabel('catching-coil voltage (V)')
    ax_u.set_xlabel('time since release (ms)')
    ax_y.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_histogram(summary, path):
    """Distribution of |impact velocity| over the run."""
    v = [abs(c['contact_velocity']) for c in summary['cycles'] if c['contact_velocity'] is not None]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(v, bins=max(5, min(30, len(v) // 2 or 1)))
    ax.axvline(0.1, color='k', ls='--', lw=0.8)
    ax.set_xlabel('|impact velocity| (m/s)')
    ax.set_ylabel('cycles')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_scorecard(rows, soft, path):
    """The scorecard's runs (emv_bringup.scorecard): every landing's |v_c|
    per scenario, a panel per model, a colour per controller (log scale, a
    line at ``soft``)."""
    models = sorted({m for _, m, _, _ in rows})
    scenarios = list(dict.fromkeys(s for _, _, s, _ in rows))
    controllers = sorted({c for c, _, _, _ in rows})
    fig, axes = plt.subplots(1, len(models), figsize=(4.5 * len(models), 4), squeeze=False,
                             sharey=True)
    for ax, model in zip(axes[0], models):
        for j, ctrl in enumerate(controllers):
            for c, m, s, f in rows:
                if (c, m) == (ctrl, model) and f['speeds']:
                    x = scenarios.index(s) + (j - (len(controllers) - 1) / 2) * 0.12
                    ax.plot([x] * len(f['speeds']), f['speeds'], 'o', ms=3, alpha=0.6,
                            color=f'C{j}', label=ctrl if s == scenarios[0] else None)
        ax.axhline(soft, color='k', ls='--', lw=0.8)
        ax.set_xticks(range(len(scenarios)), scenarios)
        ax.set_yscale('log')
        ax.set_title(model)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel('|impact velocity| (m/s)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_all(summary, records, out, cycles=(0, 2, 4, 19)):
    """Write learning_curve.png, cycles.png and impact_histogram.png into ``out``."""
    out = Path(out)
    plot_learning_curve(summary, out / 'learning_curve.png')
    last = summary['cycles'][-1]['cycle'] if summary['cycles'] else 0
    chosen = [c for c in cycles if c <= last] + ([last] if last not in cycles else [])
    plot_cycles(records, chosen, out / 'cycles.png')
    plot_histogram(summary, out / 'impact_histogram.png')
    return [out / 'learning_curve.png', out / 'cycles.png', out / 'impact_histogram.png']
