"""Parameter dataclasses and the ROS 2 parameter-file loader (no ROS needed)."""
import dataclasses
import math

import pytest
import yaml

from adl_slew.core.params import (ControllerParams, EstimatorParams, ManeuverParams,
                                  PlantParams, SensorParams, config_from_dict,
                                  default_config_path, load_config)
from adl_slew.core.params import TestbedConfig as Config  # not a test class for pytest

# Table 1 of the paper, typed in from the paper (not from config/).
TABLE1 = {'beam_length_m': 0.845, 'flexural_rigidity_n_m2': 0.175,
          'mass_per_length_kg_m': 9.16e-2, 'hub_inertia_kg_m2': 0.14, 'hub_radius_m': 0.0338,
          'max_torque_n_m': 0.15}
GROUPS = {'plant': PlantParams, 'sensors': SensorParams, 'maneuver': ManeuverParams,
          'controller': ControllerParams, 'estimator': EstimatorParams}

# (group, key, out-of-range value): every numeric field, one side of its range at least.
BAD_VALUES = [
    ('plant', 'beam_length_m', 0.0), ('plant', 'beam_length_m', -0.5),
    ('plant', 'flexural_rigidity_n_m2', 0.0), ('plant', 'mass_per_length_kg_m', -1.0),
    ('plant', 'hub_inertia_kg_m2', 0.0), ('plant', 'hub_radius_m', -0.01),
    ('plant', 'tip_mass_kg', -0.05), ('plant', 'tip_inertia_kg_m2', -1e-4),
    ('plant', 'damping_ratio', 0.6), ('plant', 'damping_ratio', -0.01),
    ('plant', 'n_modes', 0), ('plant', 'n_modes', 41), ('plant', 'max_torque_n_m', 0.0),
    ('plant', 'beam_length_m', math.inf), ('plant', 'flexural_rigidity_n_m2', math.nan),
    ('sensors', 'gauge_gain_v_per_n_m', 0.0), ('sensors', 'gauge_offset_v', 2e3),
    ('sensors', 'gauge_noise_v', -0.001), ('sensors', 'adc_bits', 1),
    ('sensors', 'adc_bits', 33), ('sensors', 'adc_min_v', -2e3),
    ('sensors', 'adc_max_v', -5.0), ('sensors', 'encoder_counts_per_rev', 2),
    ('sensors', 'rate_window_samples', 2),
    ('maneuver', 'slew_angle_deg', 0.0), ('maneuver', 'slew_angle_deg', 400.0),
    ('maneuver', 'sample_rate_hz', 5.0), ('maneuver', 'residual_window_s', 0.0),
    ('controller', 'allowable_root_moment_n_m', 0.0), ('controller', 'trigger_fraction', 1.0),
    ('controller', 'trigger_fraction', 0.0), ('controller', 'dl_ratio', 0.51),
    ('controller', 'dl_ratio', 0.0), ('controller', 'ei_vtol_ratio', 0.0),
    ('controller', 'plausible_omega_min_ratio', 1.5),
    ('controller', 'plausible_omega_max_ratio', 0.9),
    ('controller', 'fallback_margin_ratio', 0.9), ('controller', 'limit_margin_ratio', 0.6),
    ('controller', 'estimate_latency_s', -0.001), ('controller', 'estimate_latency_s', 2.0),
    ('estimator', 'etfe_n_fft', 8), ('estimator', 'search_min_ratio', 1.5),
    ('estimator', 'search_max_ratio', 0.5), ('estimator', 'gain_prior_ratio', -1.0),
    ('estimator', 'refine_delay_s', -0.1), ('estimator', 'refine_delay_s', 11.0),
]
# Values of the wrong type are refused too, with the same kind of message.
BAD_TYPES = [
    ('plant', 'n_modes', 2.5), ('plant', 'n_modes', True), ('sensors', 'adc_bits', '12'),
    ('plant', 'beam_length_m', 'long'), ('controller', 'adl_mode2_shaping', 'yes'),
]


def write_params(path, params: dict, node: str = '/**'):
    path.write_text(yaml.safe_dump({node: {'ros__parameters': params}}), encoding='utf-8')
    return path


def over_table1(params: dict) -> dict:
    """config/table1.yaml's parameters with ``params`` applied group by group."""
    full = load_config().to_dict()
    for group, values in params.items():
        full[group].update(values)
    return full


def test_defaults_load_and_are_table1():
    cfg = load_config()
    assert isinstance(cfg, Config)
    for key, value in TABLE1.items():
        assert getattr(cfg.plant, key) == pytest.approx(value, rel=1e-12), key
        assert getattr(PlantParams(), key) == pytest.approx(value, rel=1e-12), key
    assert cfg.plant.tip_mass_kg == 0.0 and cfg.plant.damping_ratio == 0.0
    assert cfg.maneuver.slew_angle_deg == 60.0
    assert cfg.maneuver.sample_rate_hz == 1000.0
    assert cfg.maneuver.slew_angle_rad == pytest.approx(math.pi / 3.0, rel=1e-15)
    assert cfg.maneuver.dt_s == pytest.approx(1e-3, rel=1e-15)
    assert cfg.controller.trigger_fraction == 0.22  # documented in config/table1.yaml
    assert cfg.controller.plan_lead_s == cfg.controller.estimate_latency_s == 0.015
    assert cfg.estimator.etfe_n_fft == 1024
    # The nested dict round-trips through the loader's own builder.
    assert config_from_dict(cfg.to_dict()) == cfg


def test_load_matches_the_yaml_file_key_by_key():
    with open(default_config_path(), encoding='utf-8') as stream:
        params = yaml.safe_load(stream)['/**']['ros__parameters']
    cfg = load_config().to_dict()
    for group, values in params.items():
        for key, value in values.items():
            assert cfg[group][key] == value, f'{group}.{key}'


@pytest.mark.parametrize('group, key, value', BAD_VALUES + BAD_TYPES)
def test_out_of_range_is_refused_naming_parameter_value_and_range(tmp_path, group, key, value):
    with pytest.raises(ValueError) as direct:
        GROUPS[group](**{key: value})
    with pytest.raises(ValueError) as loaded:
        load_config(write_params(tmp_path / 'bad.yaml', {group: {key: value}}))
    for message in (str(direct.value), str(loaded.value)):
        assert f'{group}.{key}' in message
        assert repr(value) in message
        assert 'allowed' in message


@pytest.mark.parametrize('group, key', [(g, f.name) for g, cls in GROUPS.items()
                                        for f in dataclasses.fields(cls)])
def test_every_default_is_accepted_over_table1(tmp_path, group, key):
    default = getattr(GROUPS[group](), key)
    cfg = load_config(write_params(tmp_path / 'one.yaml', over_table1({group: {key: default}})))
    assert getattr(getattr(cfg, group), key) == default


def test_bad_dl_rule_is_refused_by_name():
    with pytest.raises(ValueError, match=r"controller\.adl_dl_rule = 'eq12'.*eq11"):
        ControllerParams(adl_dl_rule='eq12')


def test_partial_file_is_refused_naming_the_missing_safety_values(tmp_path):
    path = write_params(tmp_path / 'p.yaml', {'maneuver': {'slew_angle_deg': 30.0},
                                              'plant': {'tip_mass_kg': 0.05}})
    with pytest.raises(ValueError, match='missing required') as info:
        load_config(path)
    for name in ('controller.allowable_root_moment_n_m', 'plant.max_torque_n_m',
                 'sensors.gauge_gain_v_per_n_m', 'maneuver.sample_rate_hz'):
        assert name in str(info.value)
    assert 'maneuver.slew_angle_deg' not in str(info.value)
    assert str(path) in str(info.value)


def test_values_with_defaults_may_be_left_out(tmp_path):
    full = load_config().to_dict()
    del full['estimator']['etfe_n_fft'], full['plant']['n_modes']
    cfg = load_config(write_params(tmp_path / 'p.yaml', full))
    assert cfg.estimator.etfe_n_fft == EstimatorParams().etfe_n_fft
    assert cfg.plant.n_modes == PlantParams().n_modes
    assert cfg.plant.beam_length_m == TABLE1['beam_length_m']


def test_node_specific_section_is_read(tmp_path):
    cfg = load_config(write_params(tmp_path / 'n.yaml',
                                   over_table1({'maneuver': {'slew_angle_deg': 45.0}}),
                                   node='adl_controller'))
    assert cfg.maneuver.slew_angle_deg == 45.0


def test_sections_merge_per_parameter_like_ros(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text(yaml.safe_dump({
        '/**': {'ros__parameters': over_table1(
            {'controller': {'allowable_root_moment_n_m': 0.02}})},
        'adl_controller': {'ros__parameters': {'controller': {'trigger_fraction': 0.3}}},
    }, sort_keys=False), encoding='utf-8')
    cfg = load_config(path)
    assert cfg.controller.trigger_fraction == 0.3
    assert cfg.controller.allowable_root_moment_n_m == 0.02


def test_unknown_key_is_refused_by_name(tmp_path):
    path = write_params(tmp_path / 'typo.yaml', {'plant': {'beam_lenght_m': 0.8}})
    with pytest.raises(ValueError, match=r'plant\.beam_lenght_m') as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_unknown_group_is_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="'plnt'"):
        load_config(write_params(tmp_path / 'typo.yaml', {'plnt': {'beam_length_m': 0.8}}))


def test_missing_file_names_it(tmp_path):
    missing = tmp_path / 'nowhere' / 'absent.yaml'
    with pytest.raises(FileNotFoundError, match='absent.yaml') as info:
        load_config(missing)
    assert str(missing) in str(info.value)


def test_file_without_ros_parameters_is_refused(tmp_path):
    path = tmp_path / 'flat.yaml'
    path.write_text(yaml.safe_dump({'plant': {'beam_length_m': 0.8}}), encoding='utf-8')
    with pytest.raises(ValueError, match='ros__parameters'):
        load_config(path)


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PlantParams().beam_length_m = 1.0


@pytest.mark.parametrize('scale', [0.5, 1.0, 2.5, 100.0])
def test_with_changes_scales_ei_only(scale):
    base = PlantParams(tip_mass_kg=0.01)
    changed = base.with_changes(scale)
    assert changed.flexural_rigidity_n_m2 == pytest.approx(0.175 * scale, rel=1e-15)
    assert dataclasses.replace(changed, flexural_rigidity_n_m2=0.175) == base


def test_with_changes_sets_tip_mass():
    changed = PlantParams().with_changes(2.0, tip_mass_kg=0.05)
    assert changed.tip_mass_kg == 0.05
    assert changed.flexural_rigidity_n_m2 == pytest.approx(0.35, rel=1e-15)
    assert PlantParams().with_changes(tip_mass_kg=0.05).flexural_rigidity_n_m2 == 0.175


@pytest.mark.parametrize('scale', [0.0, -1.0, math.nan])
def test_with_changes_refuses_bad_scale(scale):
    with pytest.raises(ValueError, match='ei_scale.*allowed'):
        PlantParams().with_changes(scale)


def test_with_changes_validates_the_result():
    with pytest.raises(ValueError, match=r'plant\.tip_mass_kg'):
        PlantParams().with_changes(1.0, tip_mass_kg=-1.0)


def test_unknown_estimator_name_is_refused_at_load(tmp_path):
    with pytest.raises(ValueError, match=r"estimator\.name = 'model-fit'"):
        load_config(write_params(tmp_path / 'e.yaml', {'estimator': {'name': 'model-fit'}}))


def test_estimation_windows_end_after_t_star_and_after_each_refinement():
    from adl_slew.core.params import EstimatorParams, estimation_window_ends
    params = EstimatorParams(refine_delay_s=0.1, refine_late_delay_s=0.45)
    assert estimation_window_ends(120, params, 1e-3) == [121, 221, 571]
    assert estimation_window_ends(120, EstimatorParams(refine_delay_s=0.0,
                                                       refine_late_delay_s=0.0), 1e-3) == [121]


def test_late_refinement_must_come_after_the_first():
    from adl_slew.core.params import EstimatorParams
    with pytest.raises(ValueError, match='estimator.refine_late_delay_s'):
        EstimatorParams(refine_delay_s=0.2, refine_late_delay_s=0.1)


def test_later_params_files_override_groups_and_skip_node_parameters(tmp_path):
    extra = tmp_path / 'extra.yaml'
    extra.write_text('/**/adl_controller:\n  ros__parameters:\n    mode: realtime\n'
                     '    controller:\n      trigger_fraction: 0.3\n')
    cfg = load_config(None, extra)
    assert cfg.controller.trigger_fraction == 0.3
    assert cfg.controller.dl_ratio == load_config().controller.dl_ratio
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    controller:\n      trigger_fractoin: 0.3\n')
    with pytest.raises(ValueError, match='controller.trigger_fractoin'):
        load_config(None, bad)
    with pytest.raises(FileNotFoundError, match='nope.yaml'):
        load_config(None, tmp_path / 'nope.yaml')


def test_paper_adl_file_is_the_paper_as_printed():
    from adl_slew.tools.runs import paper_variant

    paper = paper_variant(load_config())
    assert paper.controller.adl_dl_rule == 'eq11'
    assert paper.controller.trigger_fraction == 0.4
    assert not paper.controller.adl_mode2_shaping
    assert paper.controller.limit_margin_ratio == 0.0
    assert (paper.estimator.name, paper.estimator.refine_delay_s,
            paper.estimator.refine_late_delay_s) == ('etfe', 0.0, 0.0)
    assert paper.plant == load_config().plant
