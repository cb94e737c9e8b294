"""The testbed on a ROS 2 install: the nodes of ``adl-slew bringup`` with the same config.

    ros2 launch adl_slew testbed.launch.py controller:=adl mode:=lockstep record:=run.mcap
    ros2 service call /adl_controller/start std_srvs/srv/Trigger

Arguments: ``controller`` (bang_bang, zv, zvd, ei, dl, adl), ``estimator`` (empty: the
config's), ``mode`` (lockstep: simulation time from plant_sim's /clock; realtime: wall
clock), ``seed``, ``plant_ei_scale`` and ``plant_tip_mass_kg`` (the simulated plant only),
``record`` (an MCAP file; empty: no recorder), ``config`` (default: the installed
``config/table1.yaml``). The per-node parameters are computed by
``adl_slew.graph.bringup.node_overrides``, the function the bringup uses, so both start the same
graph. In a lab, leave out ``plant_sim`` (``use_plant_sim:=false``) and run the DAQ driver
that publishes ``daq/raw`` and executes ``torque_plan`` (see docs/topic_contract.md).

The recorder writes what produced the run into the file (the ``adl_slew.run`` record): with
``plant_sim`` the launch file gives it all (``run_info``, as the bringup does, source ``ros2
launch``); in a lab the plant is real and not known here, so the recorder describes the run
from its own parameters (model, scenario, mode; controller and seed unknown, the recorded
``controller/status`` says which controller ran).
"""
import argparse
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller', 'recorder')
ARGUMENTS = {
    'controller': ('adl', 'command generator: bang_bang, zv, zvd, ei, dl or adl'),
    'estimator': ('', 'estimator.name (empty: the config)'),
    'mode': ('lockstep', 'lockstep or realtime'),
    'seed': ('0', 'gauge noise seed'),
    'plant_ei_scale': ('1.0', 'EI of the simulated plant / EI of the model'),
    'plant_tip_mass_kg': ('', 'tip mass of the simulated plant [kg] (empty: the config)'),
    'record': ('', 'MCAP file to record to (empty: no recorder)'),
    'config': ('', 'scenario parameter file (empty: the installed table1.yaml)'),
    'use_plant_sim': ('true', 'false in a lab, where a DAQ driver replaces plant_sim'),
}


def _setup(context, *args, **kwargs):
    import json

    from adl_slew.graph.bringup import node_overrides
    from adl_slew.core.params import load_config
    from adl_slew.recording.mcap_files import run_metadata

    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    share = os.path.join(get_package_share_directory('adl_slew'), 'config')
    config = value['config'] or os.path.join(share, 'table1.yaml')
    cfg = load_config(config)
    plant = cfg.plant.with_changes(
        ei_scale=float(value['plant_ei_scale']),
        tip_mass_kg=float(value['plant_tip_mass_kg']) if value['plant_tip_mass_kg'] else None)
    run = argparse.Namespace(controller=value['controller'],
                             estimator=value['estimator'] or None, mode=value['mode'],
                             seed=int(value['seed']))
    simulated = value['use_plant_sim'].lower() == 'true'
    run_info = json.dumps(run_metadata(cfg, plant, run.controller, run.estimator, run.seed,
                                       run.mode, 'ros2 launch adl_slew testbed.launch.py')
                          ) if simulated else ''
    overrides = node_overrides(run, plant, value['record'] or 'testbed.mcap', run_info)
    names = [n for n in NODES
             if (n != 'recorder' or value['record']) and (n != 'plant_sim' or simulated)]
    return [Node(package='adl_slew', executable=name, name=name, output='screen',
                 parameters=[config, os.path.join(share, 'testbed.yaml'),
                             overrides[f'/**/{name}']['ros__parameters']])
            for name in names]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_setup)])
