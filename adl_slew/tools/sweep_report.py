"""Worst-case tables and ``sweep.png`` of a sweep, over each parameter it varied (no ROS)."""
from __future__ import annotations

from pathlib import Path

#: Worst-case quantities: row key -> title.
WORST_KEYS = {'max_root_moment_ratio': 'max root moment / allowable',
              'residual_ratio': 'residual / allowable',
              'maneuver_time_s': 'maneuver time [s]'}
#: Axis labels of the plant parameters that have one; others show their name.
AXIS_LABELS = {'ei_scale': 'plant EI / model EI [-]', 'tip_mass_kg': 'plant tip mass [kg]'}


def worst_by(rows, name: str, key: str) -> dict:
    """``{run: {value of name: worst row[key]}}``, worst over seeds and every other varied
    parameter, runs and values in the order they first appear (values sorted)."""
    values = sorted({r[name] for r in rows})
    out: dict = {}
    for r in rows:
        per_run = out.setdefault(r['run'], dict.fromkeys(values))
        seen = per_run[r[name]]
        per_run[r[name]] = r[key] if seen is None else max(seen, r[key])
    return out


def _others(names, name) -> str:
    rest = [n for n in names if n != name]
    return ' and every ' + ', '.join(rest) if rest else ''


def print_sweep(rows, names=('ei_scale',)) -> None:
    """Worst case over seeds (and the other varied parameters) per run and value of each
    varied parameter ``names``."""
    for name in names:
        for key, title in WORST_KEYS.items():
            table = worst_by(rows, name, key)
            values = next(iter(table.values()), {})
            print(f'\n{title} vs {name} (worst seed{_others(names, name)})')
            print(f'{"run":10s}' + ''.join(f'{v:>8g}' for v in values))
            for label, worst in table.items():
                print(f'{label:10s}' + ''.join(f'{w:8.3f}' for w in worst.values()))


def plot_sweep(path: Path, rows, names=('ei_scale',)) -> None:
    """Max root moment and residual / allowable vs each varied parameter (a row of two panels
    per parameter), worst over seeds and the other varied parameters, one line per run."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 4.2 * len(names)), squeeze=False)
    for name, pair in zip(names, axes):
        for ax, key in zip(pair, ('max_root_moment_ratio', 'residual_ratio')):
            for label, worst in worst_by(rows, name, key).items():
                ax.plot(list(worst), list(worst.values()), marker='o', label=label)
            ax.set_xlabel(AXIS_LABELS.get(name, f'plant {name}'))
            ax.grid(alpha=0.3)
        pair[0].axhline(1.0, color='k', ls='--', lw=1)
        pair[0].set_ylabel('max root moment / allowable [-]')
        pair[1].axhline(0.05, color='k', ls='--', lw=1)
        pair[1].set_ylabel('residual root moment / allowable [-]')
        pair[1].set_yscale('log')
        pair[0].set_title(f'worst over seeds{_others(names, name)}', fontsize=9)
    axes[0][0].legend(fontsize=8)
    fig.suptitle('Robustness to plant mismatch ' + ', '.join(names) + ' (model fixed)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
