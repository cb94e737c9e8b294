"""Writes ``docs/topic_contract.md`` from the contract and the nodes' parameter declarations.

    python -m adl_slew.tools.contract_doc > docs/topic_contract.md

The tables come from :mod:`adl_slew.contract`, the nodes' ``groups`` and
``own_parameters``, and the core dataclasses (types, defaults, numpydoc descriptions and
validation ranges), so the document cannot drift from the code.
"""
from __future__ import annotations

import sys

import yaml

from adl_slew.core.params import load_config, required_names

from adl_slew import contract
from adl_slew.nodes.adl_controller import AdlControllerNode
from adl_slew.nodes.base import LIVE_GROUPS, LIVE_PARAMETERS, core_parameter_table
from adl_slew.nodes.etfe_estimator import EtfeEstimator
from adl_slew.nodes.plant_sim import PlantSim
from adl_slew.nodes.recorder import Recorder
from adl_slew.nodes.sensor_publisher import SensorPublisher

NODE_CLASSES = (PlantSim, SensorPublisher, EtfeEstimator, AdlControllerNode, Recorder)

#: How each topic's fields carry the signals (units in brackets).
FIELD_MAPPING = {
    contract.DAQ_RAW.name: (
        'raw DAQ channels, not joints: `name = [hub_encoder_counts, root_gauge_v, '
        'hub_torque_n_m]`, `position = [encoder reading [counts] (an integer in a float64), '
        'bridge voltage at the ADC output [V], torque the driver applied from this sample on '
        '[N m]]`; `velocity`, `effort` empty (a DAQ without the torque channel: NaN)'),
    contract.GROUND_TRUTH.name: (
        '`name = [hub_joint, beam_root_joint]`; `position[0]` true hub angle [rad], '
        '`velocity[0]` true hub rate [rad/s], `effort[0]` torque applied by the motor over '
        'the sample (after saturation) [N m], `effort[1]` true root bending '
        'moment [N m]; the beam root has no position/velocity of its own (NaN)'),
    contract.MEASUREMENT.name: (
        '`name = [hub_joint, beam_root_joint]`; `position[0]` hub angle from the encoder '
        '[rad], `velocity[0]` hub rate from the Savitzky-Golay differentiator [rad/s], '
        '`effort[1]` calibrated root bending moment [N m]; `effort[0]` the torque the driver '
        'reports it applied [N m]; beam root position/velocity NaN. The bridge voltage [V] '
        'is `daq/raw` position[1]'),
    contract.TORQUE_PLAN.name: (
        'a time-stamped torque plan (revision): `header.stamp` = sample 0 of the maneuver '
        'on the driver\'s clock, `header.frame_id` = the arming id from `driver/arm`, '
        '`joint_names = [hub_joint]`; each point holds '
        '`effort[0]` [N m] from `header.stamp + time_from_start` (a sample time) until the '
        'next point; positions, velocities, accelerations empty; it replaces the plan from '
        'its first point on; the last point is 0 N m (complete plan)'),
    contract.FINAL_UNTIL.name: (
        'lockstep only: samples stamped before this time are final in the plan (the plant '
        'runs up to there)'),
    contract.PLAN_EVENTS.name: (
        'one status `driver/plan_events` per revision received: `first_sample`, '
        '`arrival_sample` (the next sample to execute), `late_samples`, `refused` (the '
        'reason or null); level OK, WARN (late) or ERROR (refused)'),
    contract.DRIVER_STATE.name: (
        'one status `driver/state` per change: `state` (`idle`, `armed`, `executing`), '
        '`arming_id`, `ended` (why the last arming ended: `completed`, `stopped`, `expired`, '
        '`hard_limit`), `hard_limit` (sample and reason of the last trip), `driver` '
        '(arming counters: armings, refusals, not-armed and foreign plans, trips), `plan` '
        '(plan counters); level ERROR after a hard-limit trip'),
    contract.ESTIMATE.name: (
        'one status `estimate`, level OK (or ERROR with the core\'s message, so that the '
        'controller need not wait); values (JSON): `estimator`, `omega_1_rad_s`, '
        '`omega_2_rad_s`, `static_gain_n_m_per_n_m`, `n_samples` (window length), `window` '
        '(`initial`, `refined_1`, ...), `t_star_s` (from the maneuver start), `dl_ratio` '
        '(eq 11), `maneuver_start_ns`, `compute_time_s`; stamp: the window\'s last sample'),
    contract.ESTIMATE_DIAGNOSTICS.name: (
        'the estimator\'s own diagnostics, JSON arrays (for `etfe`: `frequency_rad_s`, '
        '`magnitude`, `input_magnitude`, `pick_rad_s`, `input_zero_rad_s`), plus '
        '`maneuver_start_ns`, `window`, `n_samples`'),
    contract.STATUS.name: (
        'one status `controller/status`, level OK (WARN when flags are set); values (JSON): '
        '`state` (`idle`, `arming`, `starting`, `running`, `waiting_for_estimate`, `done`, '
        '`aborted`, `refused`), `reason` (why aborted or refused), `arming_id`, '
        '`hub_angle_start_rad` (the maneuver slews from there), `run_config` (the values the '
        'maneuver runs with, fixed at its start), '
        '`controller`, `estimator`, `maneuver_start_ns`, `samples` (length of the run '
        'incl. the residual window, once known), and the core `ControllerStatus` fields '
        '`phase`, `sample`, `switch_times_s`, `dl_ratio`, `a3_ratio`, `omega_1_rad_s` (in '
        'use), `t_star_s`, `flags`, `finished`, `end_time_s`, and '
        '`estimates_applied_omega_1_rad_s`, `inputs` (counters of missing, older, '
        'stale, rejected and filled samples, late estimates, clock jumps back) and `plan` '
        '(`revisions` published, `plans_made`, `plan_invalid`); '
        'published whenever anything but `sample` changes'),
    contract.DIAGNOSTICS.name: (
        'one status per node, named by the node: `publisher <topic>` and `subscription '
        '<topic>` = matched endpoints (readiness), `sample_rate_hz` (checked across nodes '
        'by the bringup), plus node values (plant: `mode`, `plan` (revisions, late, '
        'late_samples, refused, stops), `driver` (arming counts), `arming_ended_sample` '
        '(the driver sample at which the last arming ended; gone at the next arming), '
        '`injected`; sensor_publisher and '
        'etfe_estimator: `input <counter>`, `rejected <reason>`, `frozen`, `published`, '
        '`injected`, `time_jumps_backward`, `bad_messages`, etfe_estimator also '
        '`maneuvers_given_up` and `stale_status` (maneuver-ending statuses stamped at or '
        'before the sample 0 of the maneuver under way, ignored); recorder: '
        '`count <topic>`, `last_status_state`); any node: '
        '`second_publisher` (the topics it reads that had more publishers matched than this '
        'contract names, once seen), `unmatched_publishers` (the topics it reads on which the '
        'graph had more publishers than its subscription matched for 2 s: an incompatible '
        'QoS or type; once seen) and `foreign_clock` (the streams stamped on another '
        'clock than the node\'s, decades away: use_sim_time set in one and not the other); '
        'published when they change, at most at 20 Hz'),
    contract.CLOCK_TOPIC.name: 'simulation time, lockstep mode only',
}

QOS_TEXT = {name: f'{"reliable" if q.reliable else "best effort"}, '
                  f'{"transient local" if q.transient_local else "volatile"}, '
                  f'keep last {q.depth}'
            for name, q in contract.QOS.items()}


def _row(*cells) -> str:
    return '| ' + ' | '.join(str(c).replace('|', '\\|') for c in cells) + ' |'


def _type_name(value) -> str:
    return {bool: 'bool', int: 'int', float: 'double', str: 'string'}[type(value)]


def markdown() -> str:
    """The whole document."""
    lines = [
        '# Topic contract of the testbed',
        '',
        'Generated by `python -m adl_slew.tools.contract_doc` from `adl_slew/contract.py`, '
        'the nodes and the core dataclasses; do not edit by hand.',
        '',
        '## Conventions',
        '',
        '- SI units, REP 103: the hub angle theta is about +z; a positive torque accelerates '
        'it positively; the root bending moment is the moment the hub applies to the beam '
        'root, positive when the hub drives the beam towards +theta.',
        '- Every sample message is stamped with its sample time '
        '`t_start + k / maneuver.sample_rate_hz` (simulation time in lockstep mode, where '
        '`plant_sim` publishes `/clock`; wall-clock time in real-time mode).',
        '- Topic names are relative (namespaces and remapping work) except `/clock`; the '
        'start service is node-private (`/adl_controller/start`).',
        '- The 1 kHz streams are reliable with a deep history: the lockstep loop stalls on '
        'a lost sample, the rate differentiator needs consecutive samples, and a reliable '
        'keep-last writer drops samples a slow reader has not acknowledged; latest values '
        '(estimate, status, diagnostics) are transient local, depth 1 (REP 2003).',
        '- A lab replaces `plant_sim` by its DAQ driver: publish `daq/raw` as below (with '
        'the applied torque), execute `torque_plan` on its own sample clock (the torque of '
        'sample k is the plan\'s value at k; a revision arriving after its first sample '
        'applies from the next one, counted; a plan with a non-finite torque, one above the '
        'driver\'s limit or one not ending at 0 refused whole), report each revision on '
        '`driver/plan_events`, offer `driver/arm` and `driver/stop` (below) and execute only '
        'the plans of the current arming (`header.frame_id` = its id), hold its own hard '
        'limits (torque, hub angle envelope, hub rate: beyond them torque off, flagged) and '
        'publish `driver/state`.',
        '- Parameters: `--ros-args --params-file config/table1.yaml --params-file '
        'config/testbed.yaml`; the core groups map onto `adl_slew.core.params` and are '
        'validated there (a bad value is refused with the core\'s message; a node started '
        'with one logs it and exits with status 2). `testbed.yaml` has node-specific entries, '
        'which win over a `-p` given after them: override those with a later '
        '`--params-file`. Core parameters are read-only except '
        f'the groups {", ".join(f"`{g}.*`" for g in LIVE_GROUPS)} and '
        f'{", ".join(f"`{p}`" for p in LIVE_PARAMETERS)}, which take effect at the next '
        'maneuver.',
        '',
        '## Topics',
        '',
        _row('topic', 'type', 'QoS', 'published by', 'subscribed by', 'fields'),
        _row('---', '---', '---', '---', '---', '---'),
    ]
    for entry in contract.TOPICS:
        subs = list(entry.subscribers) + (['recorder'] if entry.recorded else [])
        lines.append(_row(f'`{entry.name}`', f'`{entry.type_name}`', QOS_TEXT[entry.qos],
                          ', '.join(entry.publishers), ', '.join(subs) or '-',
                          FIELD_MAPPING[entry.name]))
    lines += [
        '',
        '## Services',
        '',
        _row('service', 'type', 'node', 'meaning'),
        _row('---', '---', '---', '---'),
        _row(f'`~/{contract.START_SERVICE}`', '`std_srvs/srv/Trigger`', contract.CONTROLLER,
             'start one maneuver (refused while one runs, or with no driver): the controller '
             'arms the driver and follows `controller/status` (`arming`, `starting`, '
             '`running`, `waiting_for_estimate`, then `done`, `aborted` or `refused` with '
             'the reason)'),
        _row(f'`~/{contract.ABORT_SERVICE}`', '`std_srvs/srv/Trigger`', contract.CONTROLLER,
             'abort the maneuver under way: the driver is stopped (torque zero at once)'),
        _row(f'`{contract.ARM_SERVICE}`', '`std_srvs/srv/Trigger`', contract.PLANT,
             'arm for one maneuver (refused while armed); the reply\'s message is JSON: '
             '`arming_id` (every plan of the maneuver carries it in `header.frame_id`), '
             '`mode`, `next_sample`, `next_sample_stamp_ns`, `encoder_counts`, `limits`, '
             '`arm_timeout_s`'),
        _row(f'`{contract.STOP_SERVICE}`', '`std_srvs/srv/Trigger`', contract.PLANT,
             'torque zero from the next sample, plan dropped, arming ended'),
        '',
    ]
    for cls in NODE_CLASSES:
        lines += _node_section(cls)
    return '\n'.join(lines) + '\n'


def _node_section(cls) -> list:
    name = cls.node_name
    pubs = [t for t in contract.TOPICS if name in t.publishers]
    subs = [t for t in contract.TOPICS if name in t.subscribers or
            (name == contract.RECORDER and t.recorded)]
    doc = sys.modules[cls.__module__].__doc__ or ''
    lines = [f'## `{name}`', '', doc.strip().split('\n\n')[0].replace('\n', ' '), '',
             f'Publishes: {", ".join(f"`{t.name}`" for t in pubs) or "-"}. '
             f'Subscribes: {", ".join(f"`{t.name}`" for t in subs) or "-"}.', '',
             _row('parameter', 'type', 'default', 'config', 'meaning [unit]', 'allowed',
                  'live'),
             _row('---', '---', '---', '---', '---', '---', '---')]
    node_config = _testbed_yaml().get(f'/**/{name}', {}).get('ros__parameters', {})
    scenario = load_config().to_dict()
    for p in cls.own_parameters:
        configured = node_config.get(p.name, p.default)
        lines.append(_row(f'`{p.name}`', _type_name(p.default), f'`{p.default!r}`',
                          f'`{configured!r}`', p.description, p.constraints,
                          'no' if p.read_only else 'yes'))
    required = set(required_names(cls.groups))
    for pname, default, type_name, text, rule in core_parameter_table(cls.groups):
        live = pname.split('.')[0] in LIVE_GROUPS or pname in LIVE_PARAMETERS
        group, _, key = pname.partition('.')
        lines.append(_row(f'`{pname}`', _type_name(default),
                          'required' if pname in required else f'`{default!r}`',
                          f'`{scenario[group][key]!r}`', text, rule, 'yes' if live else 'no'))
    lines += ['', '"default" is the code\'s ("required": none, the node exits with status 2 '
              'naming it), "config" the value `config/table1.yaml` and '
              '`config/testbed.yaml` give.' if cls.own_parameters or cls.groups else '', '']
    return lines


def _testbed_yaml() -> dict:
    from adl_slew.graph.bringup import package_paths

    with open(package_paths()[1], encoding='utf-8') as stream:
        return yaml.safe_load(stream) or {}


def main() -> None:
    """Print the document."""
    print(markdown(), end='')


if __name__ == '__main__':
    main()
