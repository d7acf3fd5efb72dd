from setuptools import find_packages, setup

package_name = "rehab_bringup"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["config/fastdds.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Rehab AAN team",
    maintainer_email="rehab@example.org",
    description="Bringing the AAN graph up: the composed-process executable and its node registry, sessions (processes, the supervisor node, the run), the demo and the graph's Fast DDS profile.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["graph = rehab_bringup.graph:main"]},
)
