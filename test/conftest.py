"""Session-wide test environment: DDS confined to this machine, one ROS domain per run.

The environment is set at import time, before any test module can import rclpy, so every
rclpy in this process and every subprocess started by the suite inherits it.
"""

import contextlib
import os
import random

import helpers
import pytest

os.environ.update(helpers.ROS_ENV_VARS)
for _name in helpers.srrc_ros.DDS_ENV_UNSET:
    os.environ.pop(_name, None)
if not os.environ.get('ROS_DOMAIN_ID'):
    # One domain per run, so parallel runs (two checkouts, CI beside a developer) never meet.
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"RMW_IMPLEMENTATION={os.environ['RMW_IMPLEMENTATION']} "
            f"FASTRTPS_DEFAULT_PROFILES_FILE={os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']}")


@pytest.fixture(scope='session')
def repo_root():
    """Return the repository root as a ``pathlib.Path``."""
    return helpers.REPO_ROOT


@pytest.fixture
def ros_env():
    """Return a fresh env dict for subprocesses: ROS settings, the repo on PYTHONPATH."""
    return helpers.make_ros_env()


@pytest.fixture
def start_module_process(ros_env):
    """Start ``python -m module *args`` in the background; stopped at teardown.

    Call as ``proc = start_module_process('srrc_ros.nodes.drive', '--ros-args', ...,
    env=None)``; returns a ``subprocess.Popen`` with ``log_path`` (see helpers.process_output).
    At teardown every process still running gets SIGINT, then SIGKILL.
    """
    with started_processes() as started:
        yield lambda module, *args, env=None, cwd=None: started(helpers.start_module(
            module, *args, env=env if env is not None else ros_env, cwd=cwd))


@pytest.fixture
def start_command_process():
    """Start ``argv`` (helpers.start_command) in the background; stopped at teardown."""
    with started_processes() as started:
        yield lambda argv: started(helpers.start_command(argv))


@contextlib.contextmanager
def started_processes():
    """Yield ``started(proc) -> proc``; every process registered is stopped on exit."""
    procs = []

    def started(proc):
        procs.append(proc)
        return proc

    try:
        yield started
    finally:
        for proc in reversed(procs):
            helpers.stop_process(proc)
            proc.log_path.unlink(missing_ok=True)


@pytest.fixture
def run_module(ros_env):
    """Run ``python -m module *args`` to completion: ``run_module(module, *args, timeout=120)``.

    Returns a ``subprocess.CompletedProcess`` (stdout holds stdout+stderr); the process is
    stopped (SIGINT, then SIGKILL) if it outlives ``timeout``.
    """
    def run(module, *args, timeout=120.0, env=None, cwd=None, check=False):
        return helpers.run_module(module, *args, timeout=timeout,
                                   env=env if env is not None else ros_env, cwd=cwd, check=check)

    return run
