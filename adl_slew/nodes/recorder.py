"""``recorder``: records every testbed topic to one MCAP file (see :mod:`adl_slew.recorder`).

Raw subscriptions (the CDR bytes as received, no deserialization), reliable with a deep
history on the streams and transient-local on the latched topics (so their value from before
the recorder joined is recorded too). The subscriptions belong to a second node,
``<name>_intake``, that no executor spins: a timer drains them every ``poll_period_s``, so
the recorder wakes up 100 times a second instead of 4000 (at 1 kHz each wake-up costs more
CPU than the recording). Small chunks are flushed every ``flush_period_s``; the file is
finished (summary, footer) when the node shuts down. The node reports on ``diagnostics`` how
many messages it recorded per topic and the state of the last controller status it saw, so
that a bringup knows when everything is on disk.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from adl_slew.recorder import McapRecordingWriter, header_stamp_ns, qos_metadata

from . import contract, conversions
from .base import STEADY, NodeParameter, TestbedNode, main_for, range_parameter


def _check_path(value) -> None:
    if not isinstance(value, str) or not value:
        raise ValueError(f'output_path = {value!r} is not allowed; give a file name')


class Recorder(TestbedNode):
    """MCAP recorder of the contract's topics; see the module docstring."""

    node_name = contract.RECORDER
    groups = ()
    own_parameters = (
        NodeParameter('output_path', 'testbed.mcap', 'MCAP file to write (overwritten)',
                      _check_path, 'a file name'),
        range_parameter('flush_period_s', 0.5, 'Period of the flushes of the current '
                        'chunk to the file [s]', 0.0, 60.0, low_open=True),
        range_parameter('poll_period_s', 0.01, 'Period at which the received messages '
                        'are written [s]', 0.0, 1.0, low_open=True),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.writer = McapRecordingWriter(self.own('output_path'))
        self.node_status = {'output_path': self.own('output_path'), 'last_status_state': None,
                            'last_status_samples': None}
        self._intake = rclpy.create_node(self.get_name() + '_intake',
                                         namespace=self.get_namespace(), context=self.context)
        self._inputs = [self._record(entry) for entry in contract.RECORDED]
        self.create_timer(self.own('poll_period_s'), self._drain, clock=STEADY)
        self.create_timer(self.own('flush_period_s'), self.writer.flush, clock=STEADY)
        self.get_logger().info(f'recording {len(contract.RECORDED)} topics to '
                               f'{self.own("output_path")}')

    def _record(self, entry: contract.Topic) -> tuple:
        latched = entry.qos == 'latched'
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                         depth=contract.LATCHED_READER_DEPTH if latched else contract.STREAM_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                     else DurabilityPolicy.VOLATILE))
        topic = self._intake.resolve_topic_name(entry.name)
        profile = entry.profile
        self.writer.add_channel(topic, entry.type_name, qos_metadata(
            True, profile.durability == DurabilityPolicy.TRANSIENT_LOCAL, profile.depth))
        sub = self._intake.create_subscription(entry.msg_type, entry.name, lambda _: None, qos,
                                               raw=True)
        self._endpoints[contract.SUBSCRIPTION_KEY + entry.name] = sub.get_publisher_count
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
                self.writer.write(topic, data, now, header_stamp_ns(data))
            if entry is contract.STATUS:
                for data in taken:
                    self._note_status(data)
            if entry is not contract.DIAGNOSTICS:
                self.node_status['count ' + entry.name] = self.writer.counts[topic]

    def _note_status(self, data: bytes) -> None:
        values = conversions.diagnostic_values(
            deserialize_message(data, contract.STATUS.msg_type))
        self.node_status['last_status_state'] = values.get('state')
        self.node_status['last_status_samples'] = values.get('samples')

    def destroy_node(self):
        """Write what is left, finish the MCAP file (summary, footer), destroy the nodes."""
        try:
            self._drain()
        except Exception as exc:  # noqa: BLE001 - the context may already be shut down
            print(f'recorder: could not take the last messages: {exc}', file=sys.stderr)
        self.writer.close()
        print(f'recorder: wrote {sum(self.writer.counts.values())} messages to '
              f'{self.writer.path}', file=sys.stderr)
        self._intake.destroy_node()
        return super().destroy_node()


main = main_for(Recorder)

if __name__ == '__main__':
    main()
