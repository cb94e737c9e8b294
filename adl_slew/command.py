"""What every command line of the package shares: the exit status of bad input, and the
``--plant-*`` options of the simulated plant."""
from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line on stderr (exit status 2), like
    every other bad input of the package (the usage is one ``-h`` away)."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {one_line(message)} (see {self.prog} -h)\n')


def one_line(text) -> str:
    """``text`` with its line breaks and runs of blanks made single spaces."""
    return ' '.join(str(text).split())


def run_command(prog: str, func, *args) -> int:
    """``func(*args)`` as a command's exit status: its return value (0 for None), or 2 for bad
    input (``ValueError``, ``FileNotFoundError``), printed in one line as
    ``<prog>: error: <message>``."""
    try:
        status = func(*args)
    except (ValueError, FileNotFoundError) as exc:
        print(f'{prog}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    return 0 if status is None else status


#: ``--plant-<name>`` options of every command that simulates a plant (``simulate``,
#: ``table2``, ``bringup``; the launch file's ``plant_<name>``): keyword of
#: ``PlantParams.with_changes`` -> (default, help). They change the simulated plant only,
#: never the model the controller and estimator use.
PLANT_OPTIONS = {
    'ei_scale': (1.0, 'scale the simulated plant EI (not the model) [-]'),
    'tip_mass_kg': (None, 'tip mass of the simulated plant (not the model) [kg]'),
    'tip_inertia_kg_m2': (None, 'rotary inertia of the tip payload of the simulated plant '
                                'about its centre [kg m^2]'),
    'hub_inertia_scale': (1.0, 'scale the simulated plant hub inertia [-]'),
    'beam_mass_scale': (1.0, 'scale the simulated plant beam mass per length [-]'),
    'damping_ratio': (None, 'modal damping ratio of the simulated plant [-]'),
}


def add_plant_options(parser: argparse.ArgumentParser, skip: tuple = ()) -> None:
    """Add the :data:`PLANT_OPTIONS` but ``skip`` to ``parser`` as ``--plant-<name>``."""
    for name, (default, text) in PLANT_OPTIONS.items():
        if name not in skip:
            parser.add_argument('--plant-' + name.replace('_', '-'), type=float,
                                default=default, help=text)


def plant_changes(args, skip: tuple = ()) -> dict:
    """The ``PlantParams.with_changes`` keywords of parsed :func:`add_plant_options`."""
    return {name: getattr(args, 'plant_' + name) for name in PLANT_OPTIONS if name not in skip}


def given_changes(changes: dict) -> dict:
    """The entries of ``changes`` that change something (not None, not the default)."""
    return {name: value for name, value in changes.items()
            if value is not None and value != PLANT_OPTIONS[name][0]}


def plant_argv(changes: dict) -> list:
    """The ``--plant-*`` options that give ``changes`` (those that change something)."""
    out = []
    for name, value in given_changes(changes).items():
        out += ['--plant-' + name.replace('_', '-'), repr(float(value))]
    return out
