"""The testbed on a ROS 2 install: the nodes of ``adl-slew bringup`` with the same config.

    ros2 launch adl_slew testbed.launch.py controller:=adl mode:=lockstep record:=run.mcap
    ros2 service call /adl_controller/start std_srvs/srv/Trigger

Arguments (``ros2 launch adl_slew testbed.launch.py --show-args``): ``controller``,
``estimator``, ``mode`` (empty: lockstep with plant_sim, realtime without; lockstep:
simulation time from plant_sim's clock), ``seed``, ``plant_ei_scale``, ``plant_tip_mass_kg``,
``plant_tip_inertia_kg_m2``, ``plant_hub_inertia_scale``, ``plant_beam_mass_scale`` and
``plant_damping_ratio`` (the simulated plant only, as ``adl-slew bringup --plant-*``),
``record`` (a new MCAP file; empty: no recorder), ``config`` (default: the installed
``config/table1.yaml``), ``use_plant_sim`` and ``namespace``. They are
checked by ``adl_slew.graph.launch_args.check_launch_arguments`` before any node starts: a bad
one ends the launch at once with one line naming it. The per-node parameters are computed by
``adl_slew.graph.bringup.node_overrides``, the function the bringup uses, so both start the same
graph. In a lab, leave out ``plant_sim`` (``use_plant_sim:=false``, which forces realtime) and
run the DAQ driver that publishes ``daq/raw`` and executes ``torque_plan`` (see
docs/topic_contract.md). In a ``namespace``, every node's ``/clock`` is remapped to
``<namespace>/clock`` (the rig's own clock); a node that exits with an error shuts the whole
launch down, named in the shutdown reason.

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
from launch.actions import (DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction,
                            RegisterEventHandler)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from adl_slew.graph.launch_args import ARGUMENTS, check_launch_arguments, clock_remappings

NODES = ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller', 'recorder')


def _on_exit(name):
    def handler(event, context):
        # A node that fails takes the rig down: the rest would run on unrecorded or
        # without their plant.
        if event.returncode:
            reason = f'{name} exited with code {event.returncode}'
            return [LogInfo(msg=f'adl_slew: {reason}; shutting the testbed down'),
                    EmitEvent(event=Shutdown(reason=reason))]
        return None
    return handler


def _setup(context, *args, **kwargs):
    import json

    from adl_slew.graph.bringup import node_overrides
    from adl_slew.core.params import load_config
    from adl_slew.recording.mcap_files import run_metadata

    share = os.path.join(get_package_share_directory('adl_slew'), 'config')
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    value['config'] = value['config'] or os.path.join(share, 'table1.yaml')
    try:
        checked = check_launch_arguments(value)
    except (ValueError, FileNotFoundError) as exc:
        # One line, before any node starts; launch exits non-zero.
        raise RuntimeError(f'testbed.launch.py: {exc}') from None
    cfg = load_config(checked.config)
    plant = cfg.plant.with_changes(**checked.plant_changes())
    run = argparse.Namespace(controller=checked.controller, estimator=checked.estimator,
                             mode=checked.mode, seed=checked.seed)
    simulated = checked.use_plant_sim
    run_info = json.dumps(run_metadata(cfg, plant, run.controller, run.estimator, run.seed,
                                       run.mode, 'ros2 launch adl_slew testbed.launch.py')
                          ) if simulated else ''
    overrides = node_overrides(run, plant, checked.record or 'testbed.mcap', run_info)
    names = [n for n in NODES
             if (n != 'recorder' or checked.record) and (n != 'plant_sim' or simulated)]
    actions = []
    for name in names:
        node = Node(package='adl_slew', executable=name, name=name, output='screen',
                    namespace=checked.namespace or None,
                    remappings=clock_remappings(checked),
                    parameters=[checked.config, os.path.join(share, 'testbed.yaml'),
                                overrides[f'/**/{name}']['ros__parameters']])
        actions += [node, RegisterEventHandler(OnProcessExit(target_action=node,
                                                             on_exit=_on_exit(name)))]
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_setup)])
