from setuptools import find_packages, setup

PACKAGE = "regolith_ros"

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
    description="The project's one place for rclpy utilities: the QoS profiles of docs/interfaces.md, stamp "
                "conversions, parameter rules and declaration from typed configs, and run_node(), the main() "
                "of every node.",
    license="Apache-2.0",
)
