"""The launch file for ROS installs: launch_ros is not on PyPI, so it must at least compile;
and it must start the nodes the bringup starts, with the same configuration files."""
import ast
import py_compile
from pathlib import Path

LAUNCH = Path(__file__).resolve().parents[1] / 'launch' / 'testbed.launch.py'


def test_launch_file_compiles(tmp_path):
    py_compile.compile(str(LAUNCH), cfile=str(tmp_path / 'launch.pyc'), doraise=True)


def test_launch_file_starts_the_bringup_nodes_with_its_overrides():
    tree = ast.parse(LAUNCH.read_text())
    names = next(node.value for node in ast.walk(tree) if isinstance(node, ast.Assign)
                 and getattr(node.targets[0], 'id', None) == 'NODES')
    assert [elt.value for elt in names.elts] == ['plant_sim', 'sensor_publisher',
                                                 'etfe_estimator', 'adl_controller',
                                                 'recorder']
    text = LAUNCH.read_text()
    assert 'node_overrides' in text and 'testbed.yaml' in text and 'table1.yaml' in text


def test_bringup_command_line():
    from adl_slew.graph import bringup

    args = bringup.build_parser().parse_args([
        '--controller', 'dl', '--mode', 'realtime', '--params-file', 'a.yaml',
        '--params-file', 'b.yaml', '--json'])
    assert (args.controller, args.mode, args.params_file, args.json) == (
        'dl', 'realtime', ['a.yaml', 'b.yaml'], True)
    assert bringup.build_parser().parse_args(['--controller', 'adl']).mode == 'lockstep'


def test_overrides_with_an_estimator_have_no_yaml_alias(tmp_path):
    # rcl refuses a parameter file with YAML aliases ("Will not support aliasing").
    import yaml

    from adl_slew.graph import bringup
    from adl_slew.core.params import load_config

    args = bringup.build_parser().parse_args(['--controller', 'adl', '--estimator', 'etfe'])
    text = yaml.safe_dump(bringup.node_overrides(args, load_config().plant, tmp_path / 'a.mcap'))
    assert '&id' not in text and '*id' not in text
    document = yaml.safe_load(text)
    for node in ('etfe_estimator', 'adl_controller'):
        assert document[f'/**/{node}']['ros__parameters']['estimator'] == {'name': 'etfe'}
