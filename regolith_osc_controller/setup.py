from glob import glob

from setuptools import find_packages, setup

PACKAGE = "regolith_osc_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Regolith excavation maintainers",
    maintainer_email="maintainers@regolith-excavation.org",
    description=("Pinocchio operational space controller with per-step stiffness and damping "
                 "(and the differential-IK baseline) for the Franka Panda, and its ROS 2 node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller = regolith_osc_controller.nodes.controller:main",
        ],
    },
)
