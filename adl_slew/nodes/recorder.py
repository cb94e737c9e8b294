"""``recorder``: records every testbed topic to one MCAP file.

See :mod:`adl_slew.recording.mcap_files`.

Raw subscriptions (the CDR bytes as received, no deserialization), reliable with a deep
history on the streams and transient-local on the latched topics (so their value from before
the recorder joined is recorded too). No executor waits on the subscriptions: a timer
drains them every ``poll_period_s``, so the recorder wakes up 100 times a second instead of
4000 (at 1 kHz each wake-up costs more CPU than the recording). They belong to the recorder
node itself, taken out of the list its executor spins, so the graph has no node that does
not answer parameter requests and a ``__node`` remap names one node only. Small chunks are
flushed every ``flush_period_s``; the file is finished (summary, footer) when the node shuts
down. The node reports on ``diagnostics`` how
many messages it recorded per topic and the state of the last controller status it saw, so
that a bringup knows when everything is on disk.

What produced the run goes into the file at start, as the ``adl_slew.run`` MCAP metadata
record (:func:`adl_slew.recording.mcap_files.run_metadata`): ``adl-slew bringup`` and the
launch file give
it whole in the ``run_info`` parameter (JSON of that string map: plant, model, controller,
estimator, seed, mode). Without ``run_info`` (a lab's recorder started by hand) the recorder
writes what it knows itself: the configuration from its own parameter files (the same files
the other nodes take), the model's plant as ``plant`` (a real plant is not known to it),
controller ``unknown`` (the recorded ``controller/status`` says which ran), seed ``-1``, the
mode from ``use_sim_time`` (``lockstep`` on simulation time, else ``realtime``), the package
version and ``run_info_given: false``.

Crash safety: a ``SIGKILL`` loses what was received since the last chunk reached the file:
a chunk is written when it is full (``chunk_size_bytes``, 32 KiB: ~55 ms at 1 kHz) or at the
latest every ``flush_period_s`` (0.1 s in ``config/testbed.yaml``: what bounds it at lower
rates or between maneuvers), plus up to ``poll_period_s`` not yet taken, plus what was still
in flight from the publishers (transport lag; large only on an overloaded machine).
"""
from __future__ import annotations

import json
import os
import sys


from adl_slew import contract
from adl_slew.recording.mcap_files import (RUN_METADATA_NAME, McapRecordingWriter,
                                           qos_metadata, run_metadata)

from . import conversions, ros_qos
from .base import STEADY, NodeParameter, TestbedNode, main_for, range_parameter


def _check_path(value) -> None:
    if not isinstance(value, str) or not value:
        raise ValueError(f'output_path = {value!r} is not allowed; give a file name')


def _check_run_info(value) -> None:
    if value == '':
        return
    try:
        data = json.loads(value)
    except ValueError as exc:
        raise ValueError(f'run_info = {value[:60]!r}... is not allowed: not JSON ({exc}); '
                         'give the JSON of adl_slew.recording.mcap_files.run_metadata or an empty '
                         'string') from None
    if not isinstance(data, dict):
        raise ValueError(f'run_info = {value[:60]!r} is not allowed; give a JSON object '
                         '(string keys and values) or an empty string')


class Recorder(TestbedNode):
    """MCAP recorder of the contract's topics; see the module docstring."""

    node_name = contract.RECORDER
    # The whole configuration, only to describe the run when no ``run_info`` is given.
    groups = ('plant', 'sensors', 'maneuver', 'controller', 'estimator')
    own_parameters = (
        NodeParameter('output_path', 'testbed.mcap', 'MCAP file to write (overwritten)',
                      _check_path, 'a file name'),
        range_parameter('flush_period_s', 0.1, 'Period of the flushes of the current '
                        'chunk to the file: a killed recorder loses about this much [s]',
                        0.0, 60.0, low_open=True),
        range_parameter('poll_period_s', 0.01, 'Period at which the received messages '
                        'are written [s]', 0.0, 1.0, low_open=True),
        # At 1 kHz the recorder takes in ~0.6 MB/s: a 32 KiB chunk is full every ~55 ms,
        # so the chunks, not the flushes, bound the loss during a maneuver.
        range_parameter('chunk_size_bytes', 32 * 1024, 'Largest MCAP chunk '
                        '(uncompressed); a flush also closes one [bytes]', 1024, 2 ** 30),
        range_parameter('niceness', 0, 'Real time (no use_sim_time): added to the process '
                        'niceness at start (os.nice), so that the recorder does not take CPU '
                        'from the 1 kHz chain (driver, sensors, estimator, controller) when '
                        'the machine is busy; it then flushes later too (at 10, a SIGKILL '
                        'lost 205 ms of received data with two test suites beside it, over '
                        'the 200 ms goal), hence 0 by default. Not in lockstep, where the '
                        'recorder must keep up with the plant [-]', 0, 19),
        NodeParameter('run_info', '', 'What produced the run: JSON of the string map of '
                      'adl_slew.recording.mcap_files.run_metadata, written as the adl_slew.run '
                      'metadata record; empty: the recorder describes the run from its own '
                      'parameters',
                      _check_run_info, 'a JSON object or an empty string'),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # An unwritable path or a full disk is refused at start (exit status 2), by name.
        from adl_slew.recording.outputs import check_output_path
        check_output_path(self.own('output_path'))
        if self.own('niceness') and not self.get_parameter('use_sim_time').value:
            os.nice(self.own('niceness'))
        self.writer = McapRecordingWriter(self.own('output_path'),
                                          chunk_size_bytes=self.own('chunk_size_bytes'))
        self.writer.add_metadata(RUN_METADATA_NAME, self._run_info())
        self.node_status = {'output_path': self.own('output_path'), 'last_status_state': None,
                            'last_status_samples': None}
        self._inputs = [self._record(entry) for entry in contract.RECORDED]
        self.create_timer(self.own('poll_period_s'), self._drain, clock=STEADY)
        self.create_timer(self.own('flush_period_s'), self.writer.flush, clock=STEADY)
        self.get_logger().info(f'recording {len(contract.RECORDED)} topics to '
                               f'{self.own("output_path")}')

    def _run_info(self) -> dict:
        """The ``adl_slew.run`` record: ``run_info`` if given, else what this node knows."""
        given = self.own('run_info')
        if given:
            return {str(k): str(v) for k, v in json.loads(given).items()}
        sim_time = self.get_parameter('use_sim_time').value
        info = run_metadata(self.cfg, self.cfg.plant, 'unknown', None, -1,
                            'lockstep' if sim_time else 'realtime',
                            f'{self.get_fully_qualified_name()} (no run_info: configuration '
                            'from its parameters, plant = model, controller and seed unknown)')
        info['run_info_given'] = 'false'
        return info

    def _record(self, entry: contract.Topic) -> tuple:
        latched = entry.qos_profile.transient_local
        qos = ros_qos.qos_profile(entry.qos_profile, reliable=True,
                                  depth=(contract.LATCHED_READER_DEPTH if latched
                                         else contract.STREAM_DEPTH))
        topic = self.resolve_topic_name(entry.name)
        offered = entry.qos_profile
        self.writer.add_channel(topic, entry.type_name, qos_metadata(
            True, offered.transient_local, offered.depth))
        sub = self.create_subscription(ros_qos.msg_type(entry), entry.name, lambda _: None,
                                       qos, raw=True)
        # Executors wait only on the node's listed subscriptions (rclpy's and the events
        # executor alike): unlisted before the node is spun, this one is only drained. It
        # goes back on the list in destroy_node, which destroys it.
        self._subscriptions.remove(sub)
        self.track_subscription(entry, sub)
        return entry, topic, sub

    def _drain(self) -> None:
        """Write every message received since the last call.

        Each topic's queue is taken first and its messages logged at the time after the
        take, so that no log time precedes a message's reception.
        """
        for entry, topic, sub in self._inputs:
            taken = []
            with sub.handle:
                while True:
                    # The call rclpy's own executors make to take a message.
                    received = sub.handle.take_message(sub.msg_type, True)
                    if received is None:
                        break
                    taken.append(received[0])
            if not taken:
                continue
            now = self.get_clock().now().nanoseconds
            for data in taken:
                # MCAP times are unsigned: a stamp before 1970 (another publisher's) is
                # recorded with the log time as its publish time.
                stamp = contract.header_stamp_ns(data)
                self.writer.write(topic, data, now, stamp if stamp is None or stamp >= 0
                                  else None)
            if entry is contract.STATUS:
                for data in taken:
                    self._note_status(data)
            if entry is not contract.DIAGNOSTICS:
                self.node_status['count ' + entry.name] = self.writer.counts[topic]

    def _note_status(self, data: bytes) -> None:
        try:
            values = conversions.diagnostic_values(
                conversions.deserialize(data, ros_qos.msg_type(contract.STATUS)))
        except ValueError as exc:  # not a status: recorded all the same
            self.node_status['bad_status'] = self.node_status.get('bad_status', 0) + 1
            self.log.warning(f'controller/status that is not a status recorded: {exc}',
                             throttle_duration_sec=1.0)
            return
        self.node_status['last_status_state'] = values.get('state')
        self.node_status['last_status_samples'] = values.get('samples')

    def close_outputs(self):
        """Write what is left and finish the MCAP file (summary, footer); once."""
        if getattr(self, 'writer', None) is None or getattr(self, '_closed', False):
            return
        self._closed = True
        try:
            self._drain()
        except Exception as exc:  # noqa: BLE001 - the context may already be shut down
            print(f'recorder: could not take the last messages: {exc}', file=sys.stderr)
        self.writer.close()
        print(f'recorder: wrote {sum(self.writer.counts.values())} messages to '
              f'{self.writer.path}', file=sys.stderr)

    def destroy_node(self):
        """Finish the MCAP file (:meth:`close_outputs`, if not done yet), destroy the node."""
        self.close_outputs()
        self._subscriptions.extend(sub for _, _, sub in self._inputs)
        return super().destroy_node()


main = main_for(Recorder)

if __name__ == '__main__':
    main()
