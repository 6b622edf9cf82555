"""Helpers shared by the command-line tools: package paths and the confined DDS environment."""

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def share_dir():
    """The package's share directory: the source checkout, or the colcon/ament install."""
    checkout = PACKAGE_DIR.parent
    if (checkout / 'config').is_dir() and (checkout / 'package.xml').is_file():
        return checkout
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('srrc_ros'))
    except (ImportError, LookupError):
        return checkout


def config_path(name):
    """Path of a file in the package's config/ directory."""
    return share_dir() / 'config' / name


def confine_dds(env=None):
    """
    Return ``env`` (default: a copy of os.environ) with DDS kept on this machine.

    Sets the SHM-only Fast DDS profile unless the caller already chose a profile file, the
    Fast DDS RMW, and localhost-only discovery (DESIGN.md §1).
    """
    env = dict(os.environ if env is None else env)
    env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(config_path('fastdds_shm.xml')))
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def confine_this_process():
    """Apply :func:`confine_dds` to this process (call before rclpy.init)."""
    os.environ.update(confine_dds())
