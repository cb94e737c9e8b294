"""The comparison set of runs and the robustness sweep, as library functions (no ROS).

``adl-slew table2``, ``adl-slew sweep`` and the benchmarks run these; each run is one
:func:`adl_slew.core.simulate.simulate`.
"""
from __future__ import annotations

from pathlib import Path

from adl_slew.core.params import TestbedConfig
from adl_slew.core.simulate import simulate, table_row

#: Plant EI scales of the sweep (the model stays at Table 1).
EI_SCALES = tuple(round(0.6 + 0.1 * i, 1) for i in range(9))


def sweep_bag_name(label: str, ei_scale: float, seed: int) -> str:
    """File name of one run of ``adl-slew sweep --record DIR``: ``<run>_ei<scale>_seed<seed>``."""
    return f'{label}_ei{ei_scale:.2f}_seed{seed}.mcap'


def sweep(cfg: TestbedConfig, controllers, seeds, scales=EI_SCALES, progress=None,
          record: Path | None = None):
    """Run every controller over plant EI scales and seeds; return a list of summary rows.

    With ``record`` (a directory) every run is also written there as an offline bag
    (:func:`adl_slew.recording.offline.write_offline_bag`) named by :func:`sweep_bag_name`.
    """
    rows = []
    total = len(controllers) * len(scales) * len(seeds)
    done = 0
    bb_cache = {}
    for scale in scales:
        plant = cfg.plant.with_changes(ei_scale=scale)
        for seed in seeds:
            bb = bb_cache.setdefault((scale, seed), simulate(cfg, 'bang_bang', plant=plant,
                                                             seed=seed))
            for label, c, name, est in controllers:
                r = bb if name == 'bang_bang' else simulate(c, name, est, plant=plant,
                                                            seed=seed)
                row = table_row(r, bb)
                row.update({'run': label, 'ei_scale': scale})
                if record is not None:
                    from adl_slew.recording.offline import write_offline_bag

                    bag = Path(record) / sweep_bag_name(label, scale, seed)
                    write_offline_bag(bag, r, c, label=label, source='adl-slew sweep')
                    row['bag'] = str(bag)
                rows.append(row)
                done += 1
                if progress:
                    progress(done, total)
    return rows
