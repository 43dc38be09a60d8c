"""Where the parameter and launch files are (config/*.yaml, config/launch/*.launch.yaml).

vs_common owns them as share data: src/vs_common/config links to the repository's config/, and its
setup.py installs them into share/vs_common/config. vs_common rather than vs_tools, because vs_sim reads
them too and may depend on vs_common but not on vs_tools (which depends on vs_sim).
"""
from __future__ import annotations

from pathlib import Path

OWNER = "vs_common"


def package_share(package: str) -> Path:
    """share/PACKAGE of the ament install on AMENT_PREFIX_PATH, else the package's source directory.

    The ament index is asked first, as ``ros2 launch`` and ``ros2 run`` do: after ``source
    install/setup.bash`` the installed files are the ones in force. Without ROS (the venv of
    ``make``, ament_index_python absent or no AMENT_PREFIX_PATH), the source tree holds them, laid out
    as the share (src/vs_common/config is share/vs_common/config). LookupError if neither has it.
    """
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        pass
    else:
        try:
            return Path(get_package_share_directory(package, print_warning=False))
        except (PackageNotFoundError, EnvironmentError):
            pass
    source = Path(__file__).resolve().parents[2] / package
    if not (source / "package.xml").is_file():
        raise LookupError(f"package {package} is not in the ament index (AMENT_PREFIX_PATH) nor in {source.parent}; "
                          f"source the install's setup.bash")
    return source


def config_dir() -> Path:
    """config/ of vs_common's share (:func:`package_share`); resolved, as the tests name the files under
    the repository's config/."""
    try:
        share = package_share(OWNER)
    except LookupError as exc:
        raise FileNotFoundError(f"no config directory: {exc}") from None
    return (share / "config").resolve()


def launch_file(scenario: str) -> Path:
    """config/launch/SCENARIO.launch.yaml, the file ``ros2 launch vs_common SCENARIO.launch.yaml`` runs."""
    return config_dir() / "launch" / f"{scenario}.launch.yaml"
