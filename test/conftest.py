"""Settings shared by the tests: one ROS domain per test session.

Graph and node tests run on ``DOMAIN_ID``: ``ADL_SLEW_TEST_DOMAIN_ID`` if set, else the
session's ``ROS_DOMAIN_ID`` (``scripts/run`` and ``.ci/run`` give each session its own), else
one derived from the process id, so that concurrent sessions on one machine do not see each
other. (Derived from the process id alone, two suites run side by side on domains 61 and 215
once both landed on domain 51 and refused each other's rigs.)
"""
import os

import pytest

DOMAIN_ID = int(os.environ.get('ADL_SLEW_TEST_DOMAIN_ID')
                or os.environ.get('ROS_DOMAIN_ID') or 1 + os.getpid() % 100)


@pytest.fixture
def context():
    """A private rclpy context on :data:`DOMAIN_ID`, DDS on loopback (node tests)."""
    rclpy = pytest.importorskip('rclpy')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    yield ctx
    rclpy.try_shutdown(context=ctx)
