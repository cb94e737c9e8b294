"""Node parameters: declared from the core dataclasses with descriptors, validated by the core
(same messages), live changes refused or accepted, and the topic contract document in step.
Each node runs in a private rclpy context on an isolated DDS domain."""
import dataclasses
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from adl_slew.core.params import config_from_dict, load_config  # noqa: E402
from adl_slew import contract  # noqa: E402
from adl_slew.nodes.adl_controller import AdlControllerNode  # noqa: E402
from adl_slew.nodes.base import LIVE_GROUPS, LIVE_PARAMETERS  # noqa: E402
from adl_slew.tools.contract_doc import NODE_CLASSES  # noqa: E402
from adl_slew.nodes.plant_sim import PlantSim  # noqa: E402

CFG = load_config()
ROOT = Path(__file__).resolve().parents[1]


def scenario(groups, **changes):
    """Parameter overrides for ``groups`` from table1.yaml, with ``changes`` applied."""
    values = {f'{g}.{k}': v for g, d in CFG.to_dict().items() if g in groups
              for k, v in d.items()}
    values.update(changes)
    return [Parameter(name, value=value) for name, value in values.items()]


def make(cls, context, output_dir=None, **changes):
    overrides = scenario(cls.groups, **changes)
    if cls.node_name == contract.RECORDER:
        overrides.append(Parameter('output_path', value=str(output_dir / 'test.mcap')))
    return cls(context=context, parameter_overrides=overrides)


@pytest.mark.parametrize('cls', NODE_CLASSES, ids=lambda c: c.node_name)
def test_every_parameter_has_a_descriptor_and_the_config_is_the_cores(cls, context,
                                                                      tmp_path):
    node = make(cls, context, tmp_path)
    try:
        for group in cls.groups:
            assert getattr(node.cfg, group) == getattr(CFG, group)
        names = list(node._names)
        assert len(names) == len(cls.own_parameters) + sum(
            len(dataclasses.fields(getattr(CFG, g))) for g in cls.groups)
        for name, descriptor in zip(names, node.describe_parameters(names)):
            assert descriptor.description, name
            assert descriptor.type != ParameterType.PARAMETER_NOT_SET
            if descriptor.type in (ParameterType.PARAMETER_DOUBLE,
                                   ParameterType.PARAMETER_INTEGER):
                assert 'allowed range' in descriptor.additional_constraints, name
            if name in node._own:
                assert descriptor.read_only == node._own[name].read_only, name
            else:
                live = name.split('.')[0] in LIVE_GROUPS or name in LIVE_PARAMETERS
                assert descriptor.read_only == (not live), name
    finally:
        node.destroy_node()


def core_message(**changes) -> str:
    groups = CFG.to_dict()
    for name, value in changes.items():
        group, key = name.split('.')
        groups[group][key] = value
    with pytest.raises(ValueError) as info:
        config_from_dict(groups)
    return str(info.value)


def test_bad_live_value_is_refused_with_the_core_message(context):
    node = make(AdlControllerNode, context)
    try:
        result = node.set_parameters([Parameter('controller.dl_ratio', value=0.9)])[0]
        assert not result.successful
        assert result.reason == core_message(**{'controller.dl_ratio': 0.9})
        assert node.cfg.controller.dl_ratio == CFG.controller.dl_ratio
        result = node.set_parameters([Parameter('controller_name', value='pid')])[0]
        assert not result.successful and 'controller_name' in result.reason
    finally:
        node.destroy_node()


def test_good_live_value_changes_the_config(context):
    node = make(AdlControllerNode, context)
    try:
        assert node.set_parameters([Parameter('controller.dl_ratio', value=0.3)])[0].successful
        assert node.cfg.controller.dl_ratio == 0.3
        assert node.set_parameters([Parameter('controller_name', value='zv')])[0].successful
        assert node.own('controller_name') == 'zv'
    finally:
        node.destroy_node()


def test_model_parameters_are_read_only_while_running(context):
    node = make(PlantSim, context)
    try:
        result = node.set_parameters([Parameter('plant.beam_length_m', value=0.5)])[0]
        assert not result.successful and 'read-only' in result.reason
        assert node.set_parameters([Parameter('plant.max_torque_n_m', value=0.1)])[0].reason
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name, value', [('plant.beam_length_m', -1.0),
                                         ('sensors.adc_max_v', -6.0),
                                         ('maneuver.sample_rate_hz', 5.0)])
def test_bad_value_at_start_raises_the_core_message(context, name, value):
    with pytest.raises(ValueError) as info:
        make(PlantSim, context, **{name: value})
    assert str(info.value) == core_message(**{name: value})
    assert name in str(info.value)
    # The refused node is gone from the graph at once (the traceback held here keeps the
    # object alive): a refused /plant_sim left behind was once another rig to a bringup.
    probe = rclpy.create_node('probe', context=context)
    try:
        assert 'plant_sim' not in probe.get_node_names()
    finally:
        probe.destroy_node()


def test_topic_contract_document_names_every_topic_and_parameter():
    text = (ROOT / 'docs' / 'topic_contract.md').read_text()
    for entry in contract.TOPICS:
        assert f'`{entry.name}`' in text, entry.name
    for cls in NODE_CLASSES:
        assert f'## `{cls.node_name}`' in text
        for p in cls.own_parameters:
            assert f'`{p.name}`' in text, p.name
        for group in cls.groups:
            for f in dataclasses.fields(getattr(CFG, group)):
                assert f'`{group}.{f.name}`' in text, f'{group}.{f.name}'
