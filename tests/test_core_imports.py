"""The physics, control and learning cores and the bringup's tools (launcher, bags, the live server and
scene) import without rclpy (they run on the GPU machine and
in training without ROS); only the `nodes` subpackages may touch ROS."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

CORE_PACKAGES = ["regolith_contract", "regolith_sim", "regolith_osc_controller", "regolith_policy", "regolith_bringup"]

CHECK = textwrap.dedent("""
    import importlib, pkgutil, sys
    # Make any import of ROS fail loudly.
    for banned in ("rclpy", "rosidl_runtime_py", "regolith_msgs", "sensor_msgs", "std_msgs"):
        sys.modules[banned] = None
    package = importlib.import_module(sys.argv[1])
    imported = [package.__name__]
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if ".nodes" in info.name:
            continue
        importlib.import_module(info.name)
        imported.append(info.name)
    print(len(imported), " ".join(imported))
""")


@pytest.mark.parametrize("package", CORE_PACKAGES)
def test_core_imports_without_ros(package):
    result = subprocess.run([sys.executable, "-c", CHECK, package], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.split()[0]) >= 1
