from setuptools import find_packages, setup

PACKAGE = "regolith_contract"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Regolith excavation maintainers",
    maintainer_email="maintainers@regolith-excavation.org",
    description="The numpy-only contract every package of the project shares: Franka Panda constants, the "
                "observation and action layouts, the action-to-gain mapping, reward term names, the depth "
                "encoding and rotations.",
    license="Apache-2.0",
)
