"""The comparison set: every controller of the registry, plus the paper's ADL as printed.

One table (:data:`RUNS`) from which the offline comparison (``table2``, ``sweep``), the
graph demo (``adl-slew demo``) and the order of tables and legends (``compare``) are all
derived: a new shaper in :data:`adl_slew.core.shapers.SHAPERS` is a new controller and a new
run here without any other change.
"""
from __future__ import annotations

from dataclasses import dataclass

from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.params import TestbedConfig, default_config_path, with_params_file


@dataclass(frozen=True)
class RunSpec:
    """One run of the comparison set.

    Attributes
    ----------
    label : str
        Name of the run in recordings, tables and legends.
    controller : str
        A key of :data:`~adl_slew.core.controllers.CONTROLLERS`.
    estimator : str or None
        Estimator for ADL (None: the configuration's).
    params_files : tuple of str
        Parameter files of ``config/`` applied over the configuration, in order.
    """

    label: str
    controller: str
    estimator: str | None = None
    params_files: tuple = ()

    def config(self, cfg: TestbedConfig) -> TestbedConfig:
        """``cfg`` with this run's parameter files applied."""
        for name in self.params_files:
            cfg = with_params_file(cfg, default_config_path().parent / name)
        return cfg

    def bringup_arguments(self) -> list:
        """The ``adl-slew bringup`` arguments of this run (without ``--record``)."""
        args = ['--controller', self.controller, '--label', self.label]
        if self.estimator is not None:
            args += ['--estimator', self.estimator]
        for name in self.params_files:
            args += ['--params-file', str(default_config_path().parent / name)]
        return args


#: The paper's ADL as printed (``config/paper_adl.yaml``): t* at 40 %, eq (11), ETFE, no
#: split, margin or refinement.
PAPER_ADL = RunSpec('adl_paper', 'adl', 'etfe', ('paper_adl.yaml',))
#: Every controller in registry order, the paper's ADL just before ours.
RUNS = (tuple(RunSpec(name, name) for name in CONTROLLERS if name != 'adl')
        + (PAPER_ADL, RunSpec('adl', 'adl')))
RUN_LABELS = tuple(run.label for run in RUNS)


def paper_variant(cfg: TestbedConfig) -> TestbedConfig:
    """The paper's ADL as printed over ``cfg`` (:data:`PAPER_ADL`)."""
    return PAPER_ADL.config(cfg)


def default_runs(cfg: TestbedConfig) -> list:
    """(label, config, controller, estimator) of every run of :data:`RUNS`."""
    return [(run.label, run.config(cfg), run.controller,
             run.estimator if run.controller == 'adl' else None) for run in RUNS]
