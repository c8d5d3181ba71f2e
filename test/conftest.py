"""Session-wide test isolation for ROS 2.

Runs before any test module imports rclpy: every pytest session gets its own DDS domain
(derived from the pid, 1..101, never the default 0) and discovery stays on localhost, so
parallel runs and other ROS processes on the machine never cross-talk. Child processes
started by graph tests inherit both variables. The ``ros`` / ``ros_module`` fixtures
initialise rclpy's default context for a test / a module.
"""

import os

import pytest

os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def _default_context():
    import rclpy  # here, not at the top: the environment above comes first

    rclpy.init()
    try:
        yield
    finally:
        rclpy.try_shutdown()


@pytest.fixture
def ros():
    """rclpy's default context, initialised for one test."""
    yield from _default_context()


@pytest.fixture(scope='module')
def ros_module():
    """rclpy's default context, initialised for a module (for module-scoped graphs)."""
    yield from _default_context()
