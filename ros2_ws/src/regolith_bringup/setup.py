from glob import glob

from setuptools import find_packages, setup

PACKAGE = "regolith_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Regolith excavation maintainers",
    maintainer_email="maintainers@regolith-excavation.org",
    description=("Brings the regolith excavation graph up from one YAML configuration on pip or native ROS 2 "
                 "installs, and records every run to MCAP."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "graph = regolith_bringup.launcher:main",
            "recorder = regolith_bringup.nodes.recorder:main",
            "player = regolith_bringup.nodes.player:main",
            "foxglove_bridge = regolith_bringup.nodes.foxglove_bridge:main",
        ],
    },
)
