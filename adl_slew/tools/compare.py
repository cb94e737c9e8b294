"""``adl-slew compare``: the paper's Table 2 and figures from recorded runs (no ROS needed).

Each recording (a graph run of ``adl-slew bringup --record`` or an offline bag of
``adl-slew sweep --record``) is turned into the core ``SimulationResult`` by
:func:`adl_slew.recording.mcap_files.maneuver_result` with the configuration and plant of its
run metadata,
so every number is the one the live run or the simulation reports (``summary()``); nothing is
re-measured here. On top: percentages of bang-bang (when a bang-bang run of the same plant and
seed is among the inputs) and of the allowable moment, and the estimate's error against the
true plant of the run metadata.

Outputs (``--out DIR``): ``table2.md``, ``table2.csv``, ``table2.json`` (one row per run),
``runs.png`` (torque, root moment with the allowable level, slew angle vs time, overlaid;
Figs 10-18), ``spectrum.png`` (the ETFE of a long record and of the t* window with the pick;
Figs 8 and 9) and, when the runs span several plant EI scales, ``sweep.png`` (max moment and
residual vs EI scale per run label, worst over seeds).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adl_slew import command
from adl_slew.core.metrics import worst
from adl_slew.core.plant import modal_model
from adl_slew.core.simulate import SimulationResult
from adl_slew.recording.mcap_files import (Recording, check_mcap_file, maneuver_result,
                                           read_recording, read_run_record)
from adl_slew.tools.runs import RUN_LABELS

#: Print the full table up to this many runs (more: the worst case per label and EI scale).
MAX_PRINTED_ROWS = 40
#: Runs overlaid in ``runs.png`` and rows of ``spectrum.png`` at most.
MAX_OVERLAID_RUNS = 8
MAX_SPECTRUM_RUNS = 3


@dataclass(frozen=True)
class LoadedRun:
    """One recording with what it says about itself."""

    path: Path
    label: str
    cfg: object
    plant: object
    seed: int
    recording: Recording
    result: SimulationResult
    has_metadata: bool

    @property
    def ei_scale(self) -> float:
        """Plant EI / model EI [-]."""
        return (self.plant.flexural_rigidity_n_m2
                / self.cfg.plant.flexural_rigidity_n_m2)

    @property
    def group(self) -> tuple:
        """Runs on the same plant with the same seed compare with one bang-bang run."""
        return (tuple(sorted(dataclasses.asdict(self.plant).items())), self.seed)


def mcap_files(inputs) -> list:
    """The ``.mcap`` files named, a directory standing for the files in it (sorted)."""
    files = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found = sorted(path.glob('*.mcap'))
            if not found:
                raise ValueError(f'directory {str(path)!r} holds no .mcap file')
            files.extend(found)
        else:
            files.append(check_mcap_file(path, 'file'))
    if not files:
        raise ValueError('no recording given; name .mcap files or a directory of them')
    return files


def load_run(path, config: str | None = None) -> LoadedRun:
    """Read a recording and rebuild its maneuver (see the module docstring).

    Without run metadata the configuration is ``config`` (or the package's default), the
    plant the model, the seed 0 and the controller the one of the controller status.
    """
    from adl_slew.core.params import load_config
    from adl_slew.recording.mcap_files import decode_run_metadata

    path = check_mcap_file(path, 'file')
    # The recording first: a damaged file is reported as such, before its metadata.
    rec = read_recording(path)
    raw = read_run_record(path)
    try:
        info = None if raw is None else decode_run_metadata(raw)
    except ValueError as exc:
        raise ValueError(f'file = {str(path)!r}: {exc}') from None
    cfg = load_config(config) if config or info is None else info.config
    plant = info.plant if info is not None else cfg.plant
    if info is not None:
        controller, seed = info.controller, info.seed
    else:
        done = [s for s in rec.status if s.get('state') == 'done']
        if not done:
            raise ValueError(f'{path}: no finished maneuver (no "done" controller status)')
        controller, seed = done[-1]['controller'], 0
    try:
        result = maneuver_result(rec, cfg, plant, controller, seed)
    except ValueError as exc:
        raise ValueError(f'{path}: {exc}') from None
    label = (raw or {}).get('label') or controller
    return LoadedRun(path, label, cfg, plant, seed, rec, result, info is not None)


def _ratio_error(value, true) -> float | None:
    return None if value is None else value / true - 1.0


def table_rows(runs: list) -> list:
    """One row per run: ``summary()`` plus percentages, EI scale and estimate errors."""
    from adl_slew.core.simulate import table_row

    bang_bang = {}
    for run in runs:
        if run.result.controller == 'bang_bang':
            bang_bang.setdefault(run.group, run.result)
    rows = []
    for run in runs:
        row = {'run': run.label, 'file': str(run.path), 'ei_scale': run.ei_scale}
        row.update(table_row(run.result, bang_bang.get(run.group)))
        omega = modal_model(run.plant).flexible_omega_rad_s
        row['omega_2_true_rad_s'] = float(omega[1])
        row['omega_1_estimate_error_ratio'] = _ratio_error(row['omega_1_estimate_rad_s'],
                                                           row['omega_1_true_rad_s'])
        row['omega_2_estimate_error_ratio'] = _ratio_error(row['omega_2_estimate_rad_s'],
                                                           float(omega[1]))
        row['omega_1_refined_error_ratio'] = _ratio_error(row['omega_1_refined_rad_s'],
                                                          row['omega_1_true_rad_s'])
        gain = run.cfg.sensors.gauge_gain_v_per_n_m
        row['max_root_moment_v'] = row['max_root_moment_n_m'] * gain
        row['residual_root_moment_v'] = row['residual_root_moment_n_m'] * gain
        row['run_metadata'] = run.has_metadata
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- tables
_COLUMNS = (
    ('run', 'run', '{}'), ('EI x', 'ei_scale', '{:.2f}'), ('seed', 'seed', '{}'),
    ('max [N m]', 'max_root_moment_n_m', '{:.5f}'),
    ('max %BB', 'max_pct_of_bang_bang', '{:.1f}'),
    ('max %allow', 'max_pct_of_allowable', '{:.1f}'),
    ('residual [N m]', 'residual_root_moment_n_m', '{:.5f}'),
    ('res %BB', 'residual_pct_of_bang_bang', '{:.1f}'),
    ('res %allow', 'residual_pct_of_allowable', '{:.1f}'),
    ('time [s]', 'maneuver_time_s', '{:.3f}'),
    ('final err [mrad]', 'final_angle_error_mrad', '{:.3f}'),
    ('w1 at t* [rad/s]', 'omega_1_estimate_rad_s', '{:.4f}'),
    ('err', 'omega_1_estimate_error_pct', '{:+.2f} %'),
    ('w2 at t* [rad/s]', 'omega_2_estimate_rad_s', '{:.3f}'),
    ('err', 'omega_2_estimate_error_pct', '{:+.2f} %'),
    ('w1 final [rad/s]', 'omega_1_refined_rad_s', '{:.4f}'),
    ('err', 'omega_1_refined_error_pct', '{:+.2f} %'),
    ('flags', 'flags', '{}'),
)


def _cell(row: dict, key: str, fmt: str) -> str:
    if key == 'final_angle_error_mrad':
        value = 1e3 * row['final_angle_error_rad']
    elif key.endswith('_error_pct'):
        ratio = row[key.replace('_pct', '_ratio')]
        value = None if ratio is None else 100 * ratio
    elif key == 'flags':
        value = ', '.join(row['flags']) or '-'
    else:
        value = row[key]
    return '-' if value is None else fmt.format(value)


def markdown_table(rows: list) -> str:
    """The rows as a markdown table (the columns of ``_COLUMNS``)."""
    lines = ['| ' + ' | '.join(head for head, _, _ in _COLUMNS) + ' |',
             '|' + '|'.join(' --- ' for _ in _COLUMNS) + '|']
    for row in rows:
        lines.append('| ' + ' | '.join(_cell(row, key, fmt) for _, key, fmt in _COLUMNS)
                     + ' |')
    return '\n'.join(lines)


def worst_case_table(rows: list) -> str:
    """Worst over seeds per run label and EI scale: max moment, residual, time (markdown)."""
    labels = list(dict.fromkeys(r['run'] for r in rows))
    scales = sorted({round(r['ei_scale'], 6) for r in rows})
    parts = []
    for key, title in (('max_root_moment_ratio', 'max root moment / allowable'),
                       ('residual_ratio', 'residual root moment / allowable'),
                       ('maneuver_time_s', 'maneuver time [s]')):
        lines = [f'{title}, worst over seeds', '',
                 '| run | ' + ' | '.join(f'EI x {s:g}' for s in scales) + ' |',
                 '|' + '|'.join(' --- ' for _ in range(len(scales) + 1)) + '|']
        for label in labels:
            cells = []
            for s in scales:
                values = [r[key] for r in rows
                          if r['run'] == label and round(r['ei_scale'], 6) == s]
                cells.append(f'{worst(values):.3f}' if values else '-')
            lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
        parts.append('\n'.join(lines))
    return '\n\n'.join(parts)


def csv_text(rows: list) -> str:
    """The rows as CSV (lists joined by spaces; None empty)."""
    keys = list(dict.fromkeys(k for row in rows for k in row))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys, lineterminator='\n')
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (' '.join(str(v) for v in row[k]) if isinstance(row.get(k), list)
                             else ('' if row.get(k) is None else row[k])) for k in keys})
    return buffer.getvalue()


# ----------------------------------------------------------------------------- figures
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _overlaid(runs: list) -> list:
    """The runs of ``runs.png``: the group (plant, seed) nearest the model, at most 8."""
    groups = {}
    for run in runs:
        groups.setdefault(run.group, []).append(run)
    best = min(groups.values(), key=lambda g: (abs(g[0].ei_scale - 1.0), g[0].seed))
    return best[:MAX_OVERLAID_RUNS]


def plot_runs(path: Path, runs: list) -> None:
    """Torque, root moment (allowable level both signs) and slew angle vs time (Figs 10-18)."""
    plt = _pyplot()
    shown = _overlaid(runs)
    cfg = shown[0].cfg
    allow = cfg.controller.allowable_root_moment_n_m
    gain = cfg.sensors.gauge_gain_v_per_n_m
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for run in shown:
        r = run.result
        line, = axes[0].plot(r.t_s, r.torque_n_m, lw=1.3, label=run.label)
        axes[1].plot(r.t_s, r.root_moment_n_m, lw=1.0, color=line.get_color())
        axes[2].plot(r.t_s, np.degrees(r.hub_angle_rad), lw=1.3, color=line.get_color())
        end = r.metrics.maneuver_time_s
        for ax in axes:
            ax.axvline(end, color=line.get_color(), lw=0.6, ls=':')
    for sign in (1, -1):
        axes[1].axhline(sign * allow, color='k', ls='--', lw=1.0)
    axes[1].annotate(f'allowable +/-{allow:.4g} N m', xy=(0.995, allow), ha='right',
                     va='bottom', xycoords=('axes fraction', 'data'), fontsize=9)
    volts = axes[1].secondary_yaxis('right', functions=(lambda m: m * gain,
                                                        lambda v: v / gain))
    volts.set_ylabel('gauge output [V]')
    axes[2].axhline(cfg.maneuver.slew_angle_deg, color='k', ls='--', lw=1.0)
    axes[2].annotate(f'target {cfg.maneuver.slew_angle_deg:g} deg', xy=(0.995,
                     cfg.maneuver.slew_angle_deg), xycoords=('axes fraction', 'data'),
                     ha='right', va='top', fontsize=9)
    axes[0].set_ylabel('torque [N m]')
    axes[1].set_ylabel('root bending moment [N m]')
    axes[2].set_ylabel('slew angle [deg]')
    axes[2].set_xlabel('time from the maneuver start [s] (dotted: end of the command)')
    run0 = shown[0]
    axes[0].set_title(f'Slew of {cfg.maneuver.slew_angle_deg:g} deg, plant EI x '
                      f'{run0.ei_scale:g}, seed {run0.seed}: torque, true root moment and hub '
                      'angle (cf. Figs 10-18)', fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.legend(loc='upper center', ncol=min(len(shown), 8), fontsize=9,
               bbox_to_anchor=(0.5, 0.995), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _etfe(cfg, torque, moment, n_fft: int | None = None):
    from adl_slew.core.estimators import EstimationWindow, etfe
    from adl_slew.core.maneuver import noise_std_n_m

    params = cfg.estimator
    if n_fft is not None:
        params = dataclasses.replace(params, etfe_n_fft=n_fft)
    window = EstimationWindow(torque_n_m=torque, moment_n_m=moment, dt_s=cfg.maneuver.dt_s,
                              noise_std_n_m=noise_std_n_m(cfg))
    return etfe(window, modal_model(cfg.plant), params)


def _spectrum_runs(runs: list) -> list:
    adl = [r for r in _overlaid(runs) if r.result.controller == 'adl']
    if not adl:
        adl = [r for r in runs if r.result.controller == 'adl']
    return (adl or _overlaid(runs)[:1])[:MAX_SPECTRUM_RUNS]


def plot_spectrum(path: Path, runs: list) -> None:
    """ETFE |Y/U| of the whole record (Fig. 8) and of the t* window with the pick (Fig. 9).

    The t* window spectrum is the live one from ``estimate/diagnostics`` when the run used
    the ETFE, else recomputed by the core ETFE on the live window (the run's own pick, e.g.
    ``model_fit``'s, is marked too).
    """
    from adl_slew.core.maneuver import run_estimates
    from adl_slew.recording.offline import recorded_maneuver

    plt = _pyplot()
    shown = _spectrum_runs(runs)
    fig, axes = plt.subplots(len(shown), 2, figsize=(13, 5.0 * len(shown)), squeeze=False)
    for row, run in zip(axes, shown):
        cfg = run.cfg
        true = modal_model(run.plant).flexible_omega_rad_s
        model = modal_model(cfg.plant).flexible_omega_rad_s
        man = recorded_maneuver(run.recording, cfg)
        n = min(man.torque_n_m.size, man.moment_n_m.size)
        n_fft = 1 << int(np.ceil(np.log2(n)))
        long = _etfe(cfg, man.torque_n_m[:n], man.moment_n_m[:n], n_fft)
        d = long.diagnostics
        keep = d['frequency_rad_s'] <= 2.2 * true[1]
        row[0].semilogy(d['frequency_rad_s'][keep], d['magnitude'][keep], lw=1.0,
                        color='tab:blue')
        row[0].set_title(f'{run.label}: ETFE of the whole record (cf. Fig. 8)\n'
                         f'{n} samples, {n_fft}-point FFT', fontsize=10)
        k_star, windows = run_estimates(cfg, cfg.estimator.name if run.result.estimator is None
                                        else run.result.estimator, man.torque_n_m,
                                        man.moment_n_m)
        live = [e for e in run.recording.estimate_diagnostics
                if e.get('maneuver_start_ns') == man.start_ns and e.get('window') == 'initial']
        if live and 'magnitude' in live[0]:
            spec, source = live[0], 'recorded estimate/diagnostics'
        elif k_star is not None:
            spec = _etfe(cfg, man.torque_n_m[:k_star + 1], man.moment_n_m[:k_star + 1])
            spec, source = dict(spec.diagnostics), 'recomputed by the core ETFE'
        else:
            spec, source = None, 'no t*: the moment never reached the trigger level'
        if spec is not None:
            freq = np.asarray(spec['frequency_rad_s'], dtype=float)
            mag = np.asarray(spec['magnitude'], dtype=float)
            keep = freq <= 2.2 * true[1]
            row[1].semilogy(freq[keep], mag[keep], marker='.', ms=4, lw=1.0, color='tab:blue',
                            label='|Y/U| (ETFE)')
            row[1].axvline(spec['pick_rad_s'], color='tab:red', lw=1.5,
                           label=f'ETFE pick {spec["pick_rad_s"]:.2f} rad/s')
            row[1].axvline(spec['input_zero_rad_s'], color='tab:purple', ls='-.', lw=1.0,
                           label=f'first zero of U: 2 pi / (N dt) = '
                           f'{spec["input_zero_rad_s"]:.2f} rad/s')
        est = run.result.estimate
        if est is not None and est.estimator != 'etfe':
            row[1].axvline(est.omega_2_rad_s, color='tab:green', lw=1.5,
                           label=f'{est.estimator} omega_2 {est.omega_2_rad_s:.2f} rad/s')
        n_window = k_star + 1 if k_star is not None else 0
        row[1].set_title(f'{run.label}: ETFE of the t* window (cf. Fig. 9)\n{n_window} '
                         f'samples, {cfg.estimator.etfe_n_fft}-point FFT; {source}',
                         fontsize=10)
        for ax in row:
            for i, style in ((0, ':'), (1, '--')):
                ax.axvline(true[i], color='k', ls=style, lw=1.0,
                           label=f'true omega_{i + 1} {true[i]:.2f} rad/s')
            ax.axvline(model[1], color='grey', ls='--', lw=0.8,
                       label=f'model omega_2 {model[1]:.2f} rad/s')
            ax.set_xlabel('frequency [rad/s]')
            ax.set_ylabel('|Y/U| [N m / N m]')
            ax.grid(alpha=0.3, which='both')
        for ax in row:
            ax.legend(fontsize=8, loc='upper center', bbox_to_anchor=(0.5, -0.16), ncol=2,
                      frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(path: Path, rows: list) -> None:
    """Max root moment and residual (/ allowable) vs plant EI scale per run label.

    Worst over seeds (markers and line) and the spread over seeds (band).
    """
    plt = _pyplot()
    labels = list(dict.fromkeys(r['run'] for r in rows))
    scales = sorted({round(r['ei_scale'], 6) for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for label in labels:
        for ax, key in zip(axes, ('max_root_moment_ratio', 'residual_ratio')):
            xs, lo, hi = [], [], []
            for s in scales:
                values = [r[key] for r in rows
                          if r['run'] == label and round(r['ei_scale'], 6) == s]
                if values:
                    xs.append(s)
                    lo.append(min(values))
                    hi.append(max(values))
            line, = ax.plot(xs, hi, marker='o', ms=4, label=label)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    axes[0].axhline(1.0, color='k', ls='--', lw=1)
    axes[0].set_ylabel('max root moment / allowable [-]')
    axes[0].set_title('max root moment during the maneuver', fontsize=10)
    axes[1].axhline(0.05, color='k', ls='--', lw=1)
    axes[1].set_ylabel('residual root moment / allowable [-]')
    axes[1].set_title('residual root moment (after the command)', fontsize=10)
    axes[1].set_yscale('log')
    n_seeds = len({r['seed'] for r in rows})
    for ax in axes:
        ax.set_xlabel('plant EI / model EI [-]')
        ax.grid(alpha=0.3, which='both')
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc='center right', fontsize=9, frameon=False)
    fig.suptitle(f'Robustness to a stiffness error: worst over {n_seeds} seed(s) (line), '
                 'range (band); dashed: allowable / 5 % of allowable', fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.87, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: Order of the known set-ups in tables and legends (others after them, by name).
LABEL_ORDER = RUN_LABELS


def run_order(run: LoadedRun) -> tuple:
    """Sort key: set-up (:data:`LABEL_ORDER`), then plant EI scale, then seed."""
    base = run.label.split(' (')[0]
    rank = LABEL_ORDER.index(base) if base in LABEL_ORDER else len(LABEL_ORDER)
    return (rank, run.label, run.ei_scale, run.seed)


def distinct_labels(runs: list) -> list:
    """Runs whose label, plant and seed coincide are told apart by their file names.

    A label names a controller set-up, so a sweep has many runs per label (one per plant and
    seed); two runs of one label on the same plant and seed (e.g. the paper's ADL and ours,
    recorded without ``--label``) would be indistinguishable in the table and the figures.
    """
    seen: dict = {}
    for run in runs:
        seen.setdefault((run.label, run.group), []).append(run)
    out = []
    for run in runs:
        if len(seen[(run.label, run.group)]) > 1:
            run = dataclasses.replace(run, label=f'{run.label} ({run.path.stem})')
        out.append(run)
    return out


# ----------------------------------------------------------------------------- command
#: What ``compare --out DIR`` writes (``sweep.png`` only for several EI scales).
OUT_FILES = ('table2.md', 'table2.csv', 'table2.json', 'runs.png', 'spectrum.png', 'sweep.png')


def compare(inputs, out: str | None = None, config: str | None = None,
            full: bool = False, stream=None, overwrite: bool = False) -> list:
    """Load the runs, print the table, write the files and figures; return the rows.

    An existing output file is refused (before anything is read) unless ``overwrite``.
    """
    from adl_slew.recording.outputs import check_output_dir

    stream = sys.stdout if stream is None else stream
    files = mcap_files(inputs)
    out_dir = check_output_dir(out, OUT_FILES, overwrite) if out else None
    runs = distinct_labels([load_run(path, config) for path in files])
    if any(Path(item).is_dir() for item in inputs):
        # A directory's files come in name order: show them in the paper's order instead.
        runs.sort(key=run_order)
    rows = table_rows(runs)
    missing = [str(r.path) for r in runs if not r.has_metadata]
    if missing:
        print(f'note: no run metadata in {", ".join(missing)}: default configuration, plant = '
              'model, seed 0', file=sys.stderr)
    many_scales = len({round(r['ei_scale'], 6) for r in rows}) > 1
    allow = runs[0].cfg.controller.allowable_root_moment_n_m
    print(f'Table 2 from {len(runs)} recording(s); allowable root moment {allow:.5g} N m; '
          'metrics on the true root moment of each run', file=stream)
    if full or len(rows) <= MAX_PRINTED_ROWS:
        print(markdown_table(rows), file=stream)
    else:
        print(f'({len(rows)} runs: the full table goes to table2.md/.csv/.json with --out; '
              'worst cases:)', file=stream)
    if many_scales:
        print('\n' + worst_case_table(rows), file=stream)
    if out_dir is not None:
        text = markdown_table(rows)
        if many_scales:
            text += '\n\n' + worst_case_table(rows)
        (out_dir / 'table2.md').write_text(text + '\n')
        (out_dir / 'table2.csv').write_text(csv_text(rows))
        (out_dir / 'table2.json').write_text(json.dumps(rows, indent=1))
        written = ['table2.md', 'table2.csv', 'table2.json', 'runs.png', 'spectrum.png']
        plot_runs(out_dir / 'runs.png', runs)
        plot_spectrum(out_dir / 'spectrum.png', runs)
        if many_scales:
            plot_sweep(out_dir / 'sweep.png', rows)
            written.append('sweep.png')
        print(f'\nwrote {", ".join(written)} in {out_dir}', file=stream)
    return rows


def build_parser() -> argparse.ArgumentParser:
    parser = command.ArgumentParser(
        prog='adl-slew compare',
        description="The paper's Table 2 and Figs 8-18 from recorded runs (MCAP), no ROS "
        'needed.')
    parser.add_argument('inputs', nargs='+', metavar='FILE.mcap|DIR',
                        help='recordings, or directories of them (e.g. adl-slew sweep --record)')
    parser.add_argument('--out', help='directory for table2.md/.csv/.json and the PNG figures')
    parser.add_argument('--config', help='configuration YAML for recordings without run '
                        'metadata (default: the package\'s)')
    parser.add_argument('--full', action='store_true',
                        help=f'print the full table even for more than {MAX_PRINTED_ROWS} runs')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace existing files in --out (default: refuse)')
    return parser


def main(argv=None) -> int:
    """``adl-slew compare A.mcap B.mcap ... | DIR [--out DIR]``; exit 0 ok, 2 bad input."""
    from adl_slew.command import run_command

    args = build_parser().parse_args(argv)
    return run_command('adl-slew compare', _compare_command, args)


def _compare_command(args) -> None:
    compare(args.inputs, args.out, args.config, args.full, overwrite=args.overwrite)


if __name__ == '__main__':
    sys.exit(main())
