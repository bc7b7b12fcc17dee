from glob import glob

from setuptools import find_packages, setup

PACKAGE = "regolith_policy"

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
    description=("DreamerV3 in PyTorch, the excavation environment API, the scripted scooping baseline "
                 "and the policy/trainer ROS 2 node."),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "policy = regolith_policy.nodes.policy:main",
            "trainer = regolith_policy.nodes.trainer:main",
        ],
    },
)
