"""The arguments of ``launch/testbed.launch.py``, checked before any node starts (no ROS, no
``launch`` needed: the launch file calls :func:`check_launch_arguments` with its strings).

Every argument comes as a string; a bad one raises ``ValueError`` naming the argument, its
value and what is allowed, so that the launch refuses at once instead of starting nodes that
exit one by one. ``mode`` empty (the default) means lockstep with the plant simulator and
real time without it (hardware cannot run in lockstep: ``use_plant_sim:=false
mode:=lockstep`` is refused). ``namespace`` puts the whole rig under one namespace; its
``/clock`` (lockstep) goes to ``<namespace>/clock`` for every node of the rig
(:func:`clock_remappings`), so two namespaced lockstep rigs on one domain do not share a
clock.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from adl_slew.command import PLANT_OPTIONS
from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.estimators import ESTIMATORS
from adl_slew.core.params import check_estimator_used, load_config

MODES = ('lockstep', 'realtime')
#: The --plant-* options of adl-slew bringup that are launch arguments of their own kind
#: (EI a scale with a default, the tip mass the config's when empty); the rest are empty for
#: unchanged.
_PLANT_OWN = ('ei_scale', 'tip_mass_kg')
_PLANT_OTHERS = tuple(name for name in PLANT_OPTIONS if name not in _PLANT_OWN)
#: name: (default, description), in the launch file's order.
ARGUMENTS = {
    'controller': ('adl', 'command generator: ' + ', '.join(CONTROLLERS)),
    'estimator': ('', 'estimator.name: ' + ', '.join(sorted(ESTIMATORS))
                  + ' (empty: the config; adl only)'),
    'mode': ('', 'lockstep or realtime (empty: lockstep with plant_sim, realtime without)'),
    'seed': ('0', 'gauge noise seed, an integer >= 0'),
    'plant_ei_scale': ('1.0', 'EI of the simulated plant / EI of the model (> 0)'),
    'plant_tip_mass_kg': ('', 'tip mass of the simulated plant [kg] (empty: the config)'),
    # The other --plant-* options of adl-slew bringup, empty for unchanged.
    **{f'plant_{name}': ('', f'{PLANT_OPTIONS[name][1]} (empty: unchanged)')
       for name in _PLANT_OTHERS},
    'record': ('', 'MCAP file to record to, new, in a writable folder (empty: no recorder)'),
    'config': ('', 'scenario parameter file (empty: the installed table1.yaml)'),
    'use_plant_sim': ('true', 'true, or false in a lab, where a DAQ driver replaces '
                      'plant_sim (forces realtime)'),
    'namespace': ('', 'ROS namespace of every node of the rig (empty: none); lockstep: '
                  '/clock becomes <namespace>/clock'),
}
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')
_INTEGER = re.compile(r'[0-9]+\Z')
_BOOLEANS = {'true': True, 'false': False}


@dataclass(frozen=True)
class LaunchArguments:
    """The checked arguments of the launch file.

    Attributes
    ----------
    controller, estimator : str, str or None
        Command generator; estimator name (None: the config's).
    mode : str
        ``lockstep`` or ``realtime`` (resolved from ``use_plant_sim`` when not given).
    seed : int
        Gauge noise seed, >= 0.
    plant_ei_scale : float
        EI of the simulated plant over the model's, > 0.
    plant_tip_mass_kg : float or None
        Tip mass of the simulated plant [kg] (None: the config's).
    record : str
        MCAP file (empty: no recorder).
    config : str
        Scenario parameter file (empty: the installed one).
    use_plant_sim : bool
        Whether plant_sim runs (False: a DAQ driver replaces it).
    namespace : str
        Absolute namespace (``/a/b``) or empty.
    plant_tip_inertia_kg_m2 : float or None
        Rotary inertia of the simulated plant's tip payload [kg m^2] (None: unchanged).
    plant_hub_inertia_scale, plant_beam_mass_scale : float or None
        Scales of the simulated plant's hub inertia and beam mass [-] (None: unchanged).
    plant_damping_ratio : float or None
        Modal damping ratio of the simulated plant [-] (None: unchanged). These four, like
        the two above, are ``PlantParams.with_changes`` keywords (:meth:`plant_changes`),
        checked by the plant itself.
    """

    controller: str
    estimator: str | None
    mode: str
    seed: int
    plant_ei_scale: float
    plant_tip_mass_kg: float | None
    record: str
    config: str
    use_plant_sim: bool
    namespace: str
    plant_tip_inertia_kg_m2: float | None = None
    plant_hub_inertia_scale: float | None = None
    plant_beam_mass_scale: float | None = None
    plant_damping_ratio: float | None = None

    def plant_changes(self) -> dict:
        """The ``PlantParams.with_changes`` keywords of the simulated plant (the ones
        given)."""
        values = {name: getattr(self, 'plant_' + name) for name in PLANT_OPTIONS}
        return {name: value for name, value in values.items() if value is not None}

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f'controller = {self.controller!r} is not allowed; allowed: '
                             + ', '.join(CONTROLLERS))
        if self.estimator is not None and self.estimator not in ESTIMATORS:
            raise ValueError(f'estimator = {self.estimator!r} is not allowed; allowed: '
                             + ', '.join(sorted(ESTIMATORS)) + ' or empty')
        check_estimator_used(self.controller, self.estimator)
        if self.mode not in MODES:
            raise ValueError(f'mode = {self.mode!r} is not allowed; allowed: lockstep, '
                             'realtime or empty')
        if self.mode == 'lockstep' and not self.use_plant_sim:
            raise ValueError('mode = \'lockstep\' is not allowed with use_plant_sim = false: '
                             'hardware runs on the wall clock; allowed: realtime or empty')
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f'seed = {self.seed!r} is not allowed; allowed: an integer >= 0')
        if not (math.isfinite(self.plant_ei_scale) and self.plant_ei_scale > 0.0):
            raise ValueError(f'plant_ei_scale = {self.plant_ei_scale!r} is not allowed; '
                             'allowed range (0, inf)')
        if self.plant_tip_mass_kg is not None and not (
                math.isfinite(self.plant_tip_mass_kg) and self.plant_tip_mass_kg >= 0.0):
            raise ValueError(f'plant_tip_mass_kg = {self.plant_tip_mass_kg!r} is not allowed; '
                             'allowed range [0, inf) or empty')
        if check_namespace(self.namespace) != self.namespace:
            raise ValueError(f'namespace = {self.namespace!r} is not allowed; give it '
                             'absolute, without a trailing /')


def _namespace_ok(namespace: str) -> bool:
    tokens = namespace.split('/')
    return tokens[0] == '' and len(tokens) > 1 and all(_TOKEN.match(t) for t in tokens[1:])


def check_namespace(text: str, what: str = 'namespace') -> str:
    """``text`` as an absolute ROS namespace (``a/b`` -> ``/a/b``; empty or ``/``: ``''``).

    Raises ``ValueError`` naming ``what`` for a namespace rcl would refuse.
    """
    namespace = '/' + text.strip().strip('/') if text.strip().strip('/') else ''
    if namespace and not _namespace_ok(namespace):
        raise ValueError(f'{what} = {text!r} is not allowed; give /name or /a/b (tokens of '
                         'letters, digits and _, not starting with a digit) or empty')
    return namespace


def clock_topic(namespace: str) -> str:
    """A rig's clock topic: ``/clock``, or ``<namespace>/clock`` in a namespace."""
    return f'{namespace.rstrip("/")}/clock' if namespace.strip('/') else '/clock'


def _number(name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f'{name} = {text!r} is not allowed; give a number') from None
    return value


def check_launch_arguments(values: dict) -> LaunchArguments:
    """Check the launch file's arguments (strings) before any node starts.

    Parameters
    ----------
    values : dict
        ``{name: string}`` for every name of :data:`ARGUMENTS` (missing ones take their
        default).

    Returns
    -------
    LaunchArguments

    Raises
    ------
    ValueError
        For an unknown argument or a bad value, naming it, its value and what is allowed;
        also a scenario file that does not load, a tip mass the plant refuses, or a record
        file that exists, is a link or a directory, or whose folder does not exist or is
        not writable.
    """
    unknown = sorted(set(values) - set(ARGUMENTS))
    if unknown:
        raise ValueError(f'launch argument {unknown[0]!r} is not known; allowed: '
                         + ', '.join(ARGUMENTS))
    text = {name: str(values.get(name, default)).strip()
            for name, (default, _) in ARGUMENTS.items()}
    use_plant_sim = _BOOLEANS.get(text['use_plant_sim'].lower())
    if use_plant_sim is None:
        raise ValueError(f'use_plant_sim = {text["use_plant_sim"]!r} is not allowed; allowed: '
                         'true or false')
    if not _INTEGER.match(text['seed']):
        raise ValueError(f'seed = {text["seed"]!r} is not allowed; allowed: an integer >= 0')
    namespace = check_namespace(text['namespace'])
    mode = text['mode'] or ('lockstep' if use_plant_sim else 'realtime')
    checked = LaunchArguments(
        controller=text['controller'], estimator=text['estimator'] or None, mode=mode,
        seed=int(text['seed']),
        plant_ei_scale=_number('plant_ei_scale', text['plant_ei_scale']),
        plant_tip_mass_kg=(_number('plant_tip_mass_kg', text['plant_tip_mass_kg'])
                           if text['plant_tip_mass_kg'] else None),
        record=text['record'], config=text['config'], use_plant_sim=use_plant_sim,
        namespace=namespace,
        **{f'plant_{name}': _number(f'plant_{name}', text[f'plant_{name}'])
           if text[f'plant_{name}'] else None
           for name in _PLANT_OTHERS})
    # A file that does not load, or a plant it refuses, is named with the bad value.
    cfg = load_config(checked.config or None)
    cfg.plant.with_changes(**checked.plant_changes())
    if checked.record:
        from adl_slew.recording.outputs import check_output_path

        # The recorder refuses the same at its start, but only after the other nodes run.
        check_output_path(checked.record, what='record')
    return checked


def clock_remappings(args: LaunchArguments) -> list:
    """Remappings every node of the rig gets: ``/clock`` to the rig's clock topic.

    Every node, not only plant_sim: a node on simulation time subscribes to ``/clock``
    (absolute, so a namespace does not move it); with the remap the whole rig, and only it,
    shares ``<namespace>/clock``.
    """
    return [('/clock', clock_topic(args.namespace))] if args.namespace else []
