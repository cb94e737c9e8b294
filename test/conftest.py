"""Settings shared by the tests: one ROS domain per test session.

Graph and node tests run on ``DOMAIN_ID`` (``ADL_SLEW_TEST_DOMAIN_ID`` if set, else derived
from the process id), so that concurrent sessions on one machine do not see each other.
"""
import os

DOMAIN_ID = int(os.environ.get('ADL_SLEW_TEST_DOMAIN_ID', 1 + os.getpid() % 100))
