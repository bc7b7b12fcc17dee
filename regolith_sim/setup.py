from glob import glob

from setuptools import find_packages, setup

PACKAGE = "regolith_sim"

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
    description=("The particle-terrain simulator: a MuJoCo Franka Panda with procedural tools digging granular "
                 "regolith simulated with NVIDIA Warp, its depth-camera renderer, and their ROS 2 nodes."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "simulator = regolith_sim.nodes.simulator:main",
            "depth_camera = regolith_sim.nodes.depth_camera:main",
        ],
    },
)
