"""Figures of a study (:mod:`emv_bringup.study`; matplotlib, Agg):
impact-velocity histograms per controller (as seed 001 Figs. 11, 12), a
robustness map of the soft share over two swept scales, and learning
curves, median with a 10-90 % band over seeds."""

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from emv_bringup.study import SCALES, SOFT, figures  # noqa: E402

__all__ = ['plot_study']


def _label(c):
    return f"{c['controller']} / {c['ilc_settings']}"


def _speeds(result):
    return [abs(x['contact_velocity']) for x in result['cycles']
            if x['landed'] and x['contact_velocity'] is not None]


def plot_histograms(runs, path):
    """|v_c| of every landing, one panel per controller / ILC setting."""
    labels = sorted({_label(c) for c, _ in runs})
    fig, axes = plt.subplots(1, len(labels), figsize=(4 * len(labels), 3.2), squeeze=False)
    for ax, label in zip(axes[0], labels):
        v = [x for c, r in runs if _label(c) == label for x in _speeds(r)]
        ax.hist(v, bins=np.logspace(-3, 1, 41))
        ax.set_xscale('log')
        ax.axvline(SOFT, color='k', ls='--', lw=0.8)
        ax.set_title(label)
        ax.set_xlabel('|impact velocity| (m/s)')
    axes[0][0].set_ylabel('events')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_robustness(runs, scales, path):
    """Soft share (mean over the other settings) over the first two swept
    scales, one panel per controller / ILC setting."""
    a, b = scales[:2]
    labels = sorted({_label(c) for c, _ in runs})
    xs = sorted({c[f'{a}_scale'] for c, _ in runs})
    ys = sorted({c[f'{b}_scale'] for c, _ in runs})
    fig, axes = plt.subplots(1, len(labels), figsize=(4 * len(labels), 3.4), squeeze=False)
    for ax, label in zip(axes[0], labels):
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                shares = [figures(r['cycles'])['soft_share'] for c, r in runs
                          if _label(c) == label and c[f'{a}_scale'] == x
                          and c[f'{b}_scale'] == y]
                shares = [s for s in shares if s is not None]
                grid[i, j] = np.mean(shares) if shares else np.nan
        im = ax.imshow(grid, origin='lower', vmin=0.0, vmax=1.0, cmap='viridis', aspect='auto')
        ax.set_xticks(range(len(xs)), [f'{x:g}' for x in xs])
        ax.set_yticks(range(len(ys)), [f'{y:g}' for y in ys])
        ax.set_xlabel(f'{a} scale')
        ax.set_ylabel(f'{b} scale')
        ax.set_title(label)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f'{grid[i, j]:.2f}', ha='center', va='center', fontsize=8,
                            color='w' if grid[i, j] < 0.5 else 'k')
    fig.colorbar(im, ax=axes[0].tolist(), label=f'share below {SOFT} m/s')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_learning_curves(runs, path):
    """|v_c| per learning iteration and direction: median and 10-90 % band
    over the runs (seeds, scales) of each controller / ILC setting that have
    that iteration (a run whose misses repeat one direction has fewer of the
    other) and landed in it."""
    labels = sorted({_label(c) for c, _ in runs})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, event, title in zip(axes, ('open', 'close'), ('openings', 'closings')):
        for k, label in enumerate(labels):
            curves = [[abs(x['contact_velocity']) if x['landed'] and
                       x['contact_velocity'] is not None else np.nan
                       for x in r['cycles'] if x['event'] == event]
                      for c, r in runs if _label(c) == label]
            n = max(map(len, curves))
            if not n:
                continue
            v = np.array([cv + [np.nan] * (n - len(cv)) for cv in curves])
            it = np.arange(1, n + 1)
            with np.errstate(all='ignore'):
                lo, med, hi = (np.nanpercentile(v, q, axis=0) for q in (10, 50, 90))
            ax.plot(it, med, color=f'C{k}', label=label)
            ax.fill_between(it, lo, hi, color=f'C{k}', alpha=0.25)
        ax.axhline(SOFT, color='k', ls='--', lw=0.8)
        ax.set_yscale('log')
        ax.set_title(title)
        ax.set_xlabel('iteration')
    axes[0].set_ylabel('|impact velocity| (m/s)')
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_study(runs, out):
    """``histograms.png``, ``learning_curves.png`` and, with two scales
    swept, ``robustness.png`` into ``out``; ``runs`` = [(config, result)]."""
    if not runs:
        return
    out = Path(out)
    plot_histograms(runs, out / 'histograms.png')
    plot_learning_curves(runs, out / 'learning_curves.png')
    swept = [s for s in SCALES if len({c[f'{s}_scale'] for c, _ in runs}) > 1]
    if len(swept) >= 2:
        plot_robustness(runs, swept, out / 'robustness.png')
