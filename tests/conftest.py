"""Shared fixtures: every device test runs on ``cpu`` and, when present, ``cuda:0``."""

import warp as wp

from warpmpm.warp_setup import quiet_warp

quiet_warp()

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", DEVICES)
