"""Fixtures of the in-process node tests."""

import pytest
import rclpy


@pytest.fixture
def context():
    """A private rclpy context, shut down after the test (the nodes under test use it)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
