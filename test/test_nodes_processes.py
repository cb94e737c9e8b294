"""Each executable, given a bad parameter, logs the core's message naming it and exits with
status 2 (as ``adl-slew`` does for bad input)."""
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

from adl_slew.graph.bringup import ros_environment  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'table1.yaml'


@pytest.mark.parametrize('executable, parameter, value, message', [
    ('plant_sim', 'plant.beam_length_m', '-1.0', 'allowed range (0.0, 100.0]'),
    ('plant_sim', 'clock_period_s', '-1.0', 'allowed range [0.0, 1.0]'),
    ('sensor_publisher', 'sensors.adc_bits', '64', 'allowed range [2, 32]'),
    ('etfe_estimator', 'estimator.name', 'fft', "choose one of ['etfe', 'model_fit']"),
    ('adl_controller', 'controller_name', 'pid', 'choose one of'),
    ('adl_controller', 'controller.dl_ratio', '0.9', 'allowed range (0.0, 0.5]'),
    ('recorder', 'flush_period_s', '-1.0', 'allowed range (0.0, 60.0]'),
])
def test_bad_parameter_exits_non_zero_naming_it(executable, parameter, value, message, tmp_path):
    cmd = [sys.executable, '-m', f'adl_slew.nodes.{executable}', '--ros-args',
           '--params-file', str(CONFIG), '-p', f'{parameter}:={value}',
           '-p', f'output_path:={tmp_path / "x.mcap"}']
    done = subprocess.run(cmd, env=ros_environment(domain_id=DOMAIN_ID), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert parameter in done.stderr and message in done.stderr, done.stderr


def test_lockstep_controller_needs_simulation_time(tmp_path):
    cmd = [sys.executable, '-m', 'adl_slew.nodes.adl_controller', '--ros-args',
           '--params-file', str(CONFIG), '-p', 'mode:=lockstep']
    done = subprocess.run(cmd, env=ros_environment(domain_id=DOMAIN_ID), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and 'use_sim_time' in done.stderr, done.stderr
