"""The comparison set of runs and the robustness sweep, as library functions (no ROS).

``adl-slew table2``, ``adl-slew sweep`` and the benchmarks run these; each run is one
:func:`adl_slew.core.simulate.simulate`. A sweep is cut into tasks, one per plant and seed
(its bang-bang reference is simulated once, in the task), which a backend
(:mod:`adl_slew.tools.backends`) runs here, on a process pool or on a Dask cluster; the rows
come back in the serial order whatever ran them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property, partial
from pathlib import Path

from adl_slew.core.params import TestbedConfig
from adl_slew.core.simulate import simulate, table_row
from adl_slew.tools.plant_grid import grid_points

#: Plant EI scales of the sweep (the model stays at Table 1).
EI_SCALES = tuple(round(0.6 + 0.1 * i, 1) for i in range(9))
#: Version of the header line of a sweep's results file (:meth:`SweepSpec.header`).
HEADER_VERSION = 1


def sweep_bag_name(label: str, ei_scale: float, seed: int) -> str:
    """File name of one run of ``adl-slew sweep --record DIR``: ``<run>_ei<scale>_seed<seed>``."""
    return f'{label}_ei{ei_scale:.2f}_seed{seed}.mcap'


def bag_name(label: str, point: dict, seed: int) -> str:
    """File name of one run of a sweep over ``point`` ({name: value} of the plant):
    :func:`sweep_bag_name` for an EI sweep, else ``<run>_<name><value>..._seed<seed>.mcap``."""
    if list(point) == ['ei_scale']:
        return sweep_bag_name(label, point['ei_scale'], seed)
    parts = ''.join(f'_{name}{value:g}' for name, value in point.items())
    return f'{label}{parts}_seed{seed}.mcap'


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: every controller on every plant of the grid with every seed.

    Parameters
    ----------
    cfg : TestbedConfig
        Scenario and model; its plant is the one the varied values change.
    controllers : tuple
        ``(label, config, controller, estimator)`` per run set-up (see
        :func:`adl_slew.tools.runs.default_runs`);
        labels are unique.
    seeds : tuple of int
        Sensor noise seeds.
    vary : dict
        ``{name: values}`` of ``PlantParams.with_changes`` keywords (see
        :func:`adl_slew.tools.plant_grid.parse_vary`); the grid is their product.
    record : str or None
        Directory for one offline bag per run (written by whoever runs the run).
    """

    cfg: TestbedConfig
    controllers: tuple
    seeds: tuple
    vary: dict
    record: str | None = None

    def __post_init__(self):
        labels = [c[0] for c in self.controllers]
        if not labels or len(set(labels)) != len(labels):
            raise ValueError(f'sweep runs = {labels!r}: allowed one or more distinct labels')
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f'sweep seeds = {list(self.seeds)!r}: allowed one or more '
                             'distinct seeds')
        if not self.vary or not all(self.vary.values()):
            raise ValueError(f'sweep vary = {self.vary!r}: allowed one or more names, each '
                             'with one or more values')

    def __getstate__(self) -> dict:
        # Each task carries the spec to its worker: without the caches, whose index of every
        # run grows with the sweep.
        return {k: v for k, v in self.__dict__.items() if k not in ('points', '_indices')}

    @cached_property
    def points(self) -> list:
        """The plants, ``{name: value}`` each, in the serial order."""
        return grid_points(self.vary)

    @property
    def total_runs(self) -> int:
        return len(self.points) * len(self.seeds) * len(self.controllers)

    @cached_property
    def _indices(self) -> dict:
        keys = [(tuple(point.values()), seed, label) for point in self.points
                for seed in self.seeds for label, *_ in self.controllers]
        return {key: i for i, key in enumerate(keys)}

    def run_index(self, row: dict) -> int:
        """Position of a row in the serial order (plant, then seed, then controller).

        Raises
        ------
        ValueError
            If the row's run, plant or seed is not in this sweep.
        """
        try:
            return self._indices[(tuple(row[name] for name in self.vary), row['seed'],
                                  row['run'])]
        except (KeyError, TypeError):
            raise ValueError(f'row of run {row.get("run")!r}, seed {row.get("seed")!r} and '
                             f'plant { {n: row.get(n) for n in self.vary} } is not in this '
                             'sweep') from None

    def header(self) -> dict:
        """The sweep's parameters as JSON values: the first line of its results file."""
        return {'adl_slew_sweep': HEADER_VERSION,
                'vary': {name: list(values) for name, values in self.vary.items()},
                'seeds': list(self.seeds),
                'runs': [{'run': label, 'controller': name, 'estimator': est,
                          'config': dataclasses.asdict(c)}
                         for label, c, name, est in self.controllers],
                'config': dataclasses.asdict(self.cfg),
                'record': self.record}

    def tasks(self, done=()) -> list:
        """The tasks still to run (runs whose index is in ``done`` are left out)."""
        done = set(done)
        n_c = len(self.controllers)
        out = []
        for i_point, point in enumerate(self.points):
            for i_seed, seed in enumerate(self.seeds):
                first = (i_point * len(self.seeds) + i_seed) * n_c
                todo = tuple(first + i for i in range(n_c) if first + i not in done)
                if todo:
                    out.append(SweepTask(point=tuple(point.items()), seed=seed, runs=todo))
        return out


@dataclass(frozen=True)
class SweepTask:
    """One plant and seed of a sweep: the runs of it to do, by index in the serial order."""

    point: tuple
    seed: int
    runs: tuple


def run_task(spec: SweepSpec, task: SweepTask) -> list:
    """Simulate the runs of one task (and its bang-bang reference, once).

    Returns
    -------
    list of (int, dict)
        Index in the serial order and summary row (:func:`table_row`, with ``run`` and the
        varied values; ``bag`` when recording) per run.
    """
    cfg = spec.cfg
    point = dict(task.point)
    plant = cfg.plant.with_changes(**point)
    bb = simulate(cfg, 'bang_bang', plant=plant, seed=task.seed)
    out = []
    for index in task.runs:
        label, c, name, est = spec.controllers[index % len(spec.controllers)]
        r = bb if name == 'bang_bang' else simulate(c, name, est, plant=plant, seed=task.seed)
        row = table_row(r, bb)
        row['run'] = label
        row.update(point)
        if spec.record is not None:
            from adl_slew.recording.offline import write_offline_bag

            bag = Path(spec.record) / bag_name(label, point, task.seed)
            write_offline_bag(bag, r, c, label=label, source='adl-slew sweep')
            row['bag'] = str(bag)
        out.append((index, row))
    return out


def run_sweep(spec: SweepSpec, backend=None, done: dict | None = None, on_rows=None,
              progress=None) -> list:
    """Run a sweep; return its rows in the serial order, whatever ran them.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    backend : object or None
        Runs the tasks (``imap_unordered(fn, tasks)``, see :mod:`adl_slew.tools.backends`);
        default: one after the other in this process.
    done : dict or None
        ``{index: row}`` of runs already done (a resumed sweep): not run again.
    on_rows : callable or None
        ``on_rows(rows)`` with the ``(index, row)`` list of each task as it arrives (e.g. the
        results file's writer).
    progress : callable or None
        ``progress(done, total)`` in runs, after each task.
    """
    from adl_slew.tools.backends import SerialBackend

    backend = SerialBackend() if backend is None else backend
    rows = dict(done or {})
    total = spec.total_runs
    tasks = spec.tasks(rows)
    if progress:
        progress(len(rows), total)
    for result in backend.imap_unordered(partial(run_task, spec), tasks):
        rows.update(result)
        if on_rows is not None:
            on_rows(result)
        if progress:
            progress(len(rows), total)
    return [rows[i] for i in sorted(rows)]


def sweep(cfg: TestbedConfig, controllers, seeds, scales=EI_SCALES, progress=None,
          record: Path | None = None, vary: dict | None = None, backend=None):
    """Run every controller over plant EI scales (or ``vary``) and seeds; return the rows.

    With ``record`` (a directory) every run is also written there as an offline bag
    (:func:`adl_slew.recording.offline.write_offline_bag`) named by :func:`bag_name`.
    ``vary`` (``{name: values}`` of ``PlantParams.with_changes`` keywords) replaces
    ``scales``; ``backend`` is as in :func:`run_sweep`.
    """
    spec = SweepSpec(cfg=cfg, controllers=tuple(controllers), seeds=tuple(seeds),
                     vary=dict(vary) if vary else {'ei_scale': tuple(scales)},
                     record=None if record is None else str(record))
    return run_sweep(spec, backend=backend, progress=progress)
