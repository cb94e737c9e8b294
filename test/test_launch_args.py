"""The launch file's arguments (``adl_slew.graph.launch_args``, no ROS) and the launch file's
own logic, run against stand-ins of ``launch``/``launch_ros`` (not on PyPI): every bad
argument is refused by name before any node is made; each node gets the rig's namespace, its
``/clock`` remap and a handler that shuts the launch down when it exits with an error;
without the plant simulator the rig runs in real time."""
import importlib.util
import os
import shutil
import sys
import types
from pathlib import Path

import pytest

from adl_slew.core.params import load_config
from adl_slew.graph.launch_args import (ARGUMENTS, check_launch_arguments, check_namespace,
                                        clock_remappings, clock_topic)

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'testbed.launch.py'


def test_defaults_give_a_lockstep_rig_without_recorder():
    args = check_launch_arguments({})
    assert (args.controller, args.estimator, args.mode, args.seed, args.plant_ei_scale,
            args.plant_tip_mass_kg, args.record, args.use_plant_sim, args.namespace) == (
        'adl', None, 'lockstep', 0, 1.0, None, '', True, '')
    assert clock_remappings(args) == []


def test_the_plant_mismatches_of_the_bringup_are_launch_arguments():
    """Every ``--plant-*`` option of ``adl-slew bringup`` is a launch argument too, empty
    for unchanged, and only the ones given reach ``PlantParams.with_changes``."""
    assert check_launch_arguments({}).plant_changes() == {'ei_scale': 1.0}
    args = check_launch_arguments({'plant_hub_inertia_scale': '0.9', 'plant_damping_ratio':
                                   '0.01', 'plant_tip_inertia_kg_m2': ' 2e-6 ',
                                   'plant_beam_mass_scale': '', 'plant_tip_mass_kg': '0.002'})
    assert args.plant_changes() == {'ei_scale': 1.0, 'tip_mass_kg': 0.002,
                                    'tip_inertia_kg_m2': 2e-6, 'hub_inertia_scale': 0.9,
                                    'damping_ratio': 0.01}


def test_without_the_plant_simulator_the_mode_is_realtime():
    assert check_launch_arguments({'use_plant_sim': 'false'}).mode == 'realtime'
    assert check_launch_arguments({'use_plant_sim': 'False', 'mode': 'realtime'}).mode \
        == 'realtime'
    with pytest.raises(ValueError, match="mode = 'lockstep' is not allowed with "
                       'use_plant_sim = false'):
        check_launch_arguments({'use_plant_sim': 'false', 'mode': 'lockstep'})


@pytest.mark.parametrize('name, value, message', [
    ('controller', 'foo', "controller = 'foo' is not allowed; allowed: bang_bang"),
    ('mode', 'bogus', "mode = 'bogus' is not allowed"),
    ('seed', 'abc', "seed = 'abc' is not allowed; allowed: an integer >= 0"),
    ('seed', '-1', "seed = '-1' is not allowed"),
    ('seed', '1.5', "seed = '1.5' is not allowed"),
    ('plant_ei_scale', 'x', "plant_ei_scale = 'x' is not allowed; give a number"),
    ('plant_ei_scale', '0', 'plant_ei_scale = 0.0 is not allowed; allowed range (0, inf)'),
    ('plant_ei_scale', 'nan', 'plant_ei_scale = nan is not allowed'),
    ('plant_tip_mass_kg', '-1', 'plant_tip_mass_kg = -1.0 is not allowed'),
    ('plant_hub_inertia_scale', '0', 'plant_hub_inertia_scale = 0.0 is out of range; '
     'allowed range (0.0, 100.0]'),
    ('plant_beam_mass_scale', 'x', "plant_beam_mass_scale = 'x' is not allowed; give a "
     'number'),
    ('plant_damping_ratio', '0.7', 'plant.damping_ratio = 0.7 is out of range; allowed range '
     '[0.0, 0.5]'),
    ('plant_tip_inertia_kg_m2', '-1e-6', 'plant.tip_inertia_kg_m2 = -1e-06 is out of range'),
    ('use_plant_sim', 'yes', "use_plant_sim = 'yes' is not allowed; allowed: true or false"),
    ('namespace', '/rig a', "namespace = '/rig a' is not allowed"),
    ('namespace', '/1rig', "namespace = '/1rig' is not allowed"),
    ('namespace', '/a//b', "namespace = '/a//b' is not allowed"),
    ('estimator', 'magic', "estimator = 'magic' is not allowed"),
    ('bogus_argument', '1', "launch argument 'bogus_argument' is not known"),
])
def test_a_bad_argument_is_refused_by_name(name, value, message):
    with pytest.raises(ValueError) as info:
        check_launch_arguments({name: value})
    assert message in str(info.value)


def test_an_estimator_with_another_controller_is_refused():
    with pytest.raises(ValueError, match="only adl uses an estimator"):
        check_launch_arguments({'controller': 'zv', 'estimator': 'etfe'})


def test_a_config_that_does_not_load_is_named(tmp_path):
    with pytest.raises((ValueError, FileNotFoundError), match='none.yaml'):
        check_launch_arguments({'config': str(tmp_path / 'none.yaml')})


def test_record_path_checks(tmp_path):
    good = tmp_path / 'run.mcap'
    assert check_launch_arguments({'record': str(good)}).record == str(good)
    with pytest.raises(ValueError, match='missing'):
        check_launch_arguments({'record': str(tmp_path / 'missing' / 'x.mcap')})
    good.write_bytes(b'old')
    with pytest.raises(ValueError, match='run.mcap'):
        check_launch_arguments({'record': str(good)})
    with pytest.raises(ValueError):
        check_launch_arguments({'record': str(tmp_path)})
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / 'locked'
        locked.mkdir()
        locked.chmod(0o500)
        try:
            with pytest.raises(ValueError, match='locked'):
                check_launch_arguments({'record': str(locked / 'x.mcap')})
        finally:
            locked.chmod(0o700)


@pytest.mark.parametrize('text, namespace', [('', ''), ('/', ''), ('rig', '/rig'),
                                             ('/rig/', '/rig'), ('/lab_1/rig_a', '/lab_1/rig_a')])
def test_namespaces_are_made_absolute(text, namespace):
    assert check_namespace(text) == namespace
    args = check_launch_arguments({'namespace': text})
    assert args.namespace == namespace
    assert clock_remappings(args) == ([('/clock', namespace + '/clock')] if namespace else [])
    assert clock_topic(namespace) == (namespace + '/clock' if namespace else '/clock')


def test_every_argument_has_a_default_and_a_description():
    assert all(isinstance(d, str) and text for d, text in ARGUMENTS.values())
    # The defaults pass.
    check_launch_arguments({name: default for name, (default, _) in ARGUMENTS.items()})


# ------------------------------------------------------- the launch file, on stand-ins
class _Action:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_modules(share: Path) -> dict:
    """Stand-ins of what the launch file imports: every action records its arguments."""
    made = []

    class Node(_Action):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    modules = {name: types.ModuleType(name) for name in (
        'launch', 'launch.actions', 'launch.event_handlers', 'launch.events',
        'launch.substitutions', 'launch_ros', 'launch_ros.actions', 'ament_index_python',
        'ament_index_python.packages')}
    modules['launch'].LaunchDescription = _Action
    for name in ('DeclareLaunchArgument', 'EmitEvent', 'LogInfo', 'OpaqueFunction',
                 'RegisterEventHandler'):
        setattr(modules['launch.actions'], name, type(name, (_Action,), {}))
    modules['launch.event_handlers'].OnProcessExit = type('OnProcessExit', (_Action,), {})
    modules['launch.events'].Shutdown = type('Shutdown', (_Action,), {})
    modules['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    modules['launch_ros.actions'].Node = Node
    modules['ament_index_python.packages'].get_package_share_directory = \
        lambda package: str(share)
    return modules, made


@pytest.fixture
def launch_file(tmp_path, monkeypatch):
    share = tmp_path / 'share'
    (share / 'config').mkdir(parents=True)
    for name in ('table1.yaml', 'testbed.yaml'):
        shutil.copy(ROOT / 'config' / name, share / 'config' / name)
    modules, made = _stub_modules(share)
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('testbed_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def setup(**given):
        context = {name: default for name, (default, _) in ARGUMENTS.items()}
        context.update(given)
        return module._setup(context)
    return module, setup, made


def test_launch_declares_every_argument(launch_file):
    module, _, _ = launch_file
    description = module.generate_launch_description()
    declared = [a.args[0] for a in description.args[0] if a.args]
    assert declared == list(ARGUMENTS)


@pytest.mark.parametrize('given, message', [
    ({'controller': 'foo'}, "controller = 'foo'"), ({'mode': 'bogus'}, "mode = 'bogus'"),
    ({'seed': 'abc'}, "seed = 'abc'"),
    ({'record': '/nonexistent/dir/x.mcap'}, '/nonexistent/dir'),
    ({'namespace': '/a b'}, "namespace = '/a b'"),
    ({'use_plant_sim': 'false', 'mode': 'lockstep'}, 'use_plant_sim = false')])
def test_launch_refuses_bad_arguments_before_any_node(launch_file, given, message):
    _, setup, made = launch_file
    with pytest.raises(RuntimeError) as info:
        setup(**given)
    assert str(info.value).startswith('testbed.launch.py: ') and message in str(info.value)
    assert '\n' not in str(info.value)
    assert made == []


def test_launch_nodes_namespace_clock_and_exit_handlers(launch_file, tmp_path):
    _, setup, made = launch_file
    actions = setup(namespace='rig_a', record=str(tmp_path / 'run.mcap'))
    assert [n.kwargs['name'] for n in made] == ['plant_sim', 'sensor_publisher',
                                                'etfe_estimator', 'adl_controller', 'recorder']
    for node in made:
        assert node.kwargs['namespace'] == '/rig_a'
        assert node.kwargs['remappings'] == [('/clock', '/rig_a/clock')]
    handlers = [a for a in actions if type(a).__name__ == 'RegisterEventHandler']
    assert [h.args[0].kwargs['target_action'] for h in handlers] == made
    on_exit = handlers[1].args[0].kwargs['on_exit']
    assert on_exit(types.SimpleNamespace(returncode=0), None) is None
    reaction = on_exit(types.SimpleNamespace(returncode=2), None)
    shutdown = reaction[-1].kwargs['event']
    assert type(shutdown).__name__ == 'Shutdown'
    assert shutdown.kwargs['reason'] == 'sensor_publisher exited with code 2'


def test_launch_gives_plant_sim_the_mismatched_plant_and_the_others_the_model(launch_file):
    _, setup, made = launch_file
    setup(plant_hub_inertia_scale='0.9', plant_damping_ratio='0.01')
    model = load_config().plant
    plant = model.with_changes(hub_inertia_scale=0.9, damping_ratio=0.01)
    own = {n.kwargs['name']: n.kwargs['parameters'][-1] for n in made}
    assert own['plant_sim']['plant'] == {
        'flexural_rigidity_n_m2': plant.flexural_rigidity_n_m2, 'tip_mass_kg': 0.0,
        'tip_inertia_kg_m2': 0.0, 'hub_inertia_kg_m2': plant.hub_inertia_kg_m2,
        'mass_per_length_kg_m': plant.mass_per_length_kg_m, 'damping_ratio': 0.01}
    assert plant.hub_inertia_kg_m2 != model.hub_inertia_kg_m2
    assert all('plant' not in values for name, values in own.items() if name != 'plant_sim')


def test_launch_without_plant_sim_runs_in_real_time(launch_file):
    _, setup, made = launch_file
    setup(use_plant_sim='false')
    assert [n.kwargs['name'] for n in made] == ['sensor_publisher', 'etfe_estimator',
                                                'adl_controller']
    for node in made:
        own = node.kwargs['parameters'][-1]
        assert own['use_sim_time'] is False
        assert node.kwargs['remappings'] == [] and node.kwargs['namespace'] is None
    assert made[-1].kwargs['parameters'][-1]['mode'] == 'realtime'
