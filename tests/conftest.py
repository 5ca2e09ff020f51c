"""Shared fixtures: every device test runs on ``cpu`` and, when present, ``cuda:0``."""

import pytest
import warp as wp

wp.config.quiet = True
if hasattr(wp, "LOG_WARNING"):  # Warp >= 1.19 reads log_level
    wp.config.log_level = wp.LOG_WARNING
wp.init()

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", DEVICES)
