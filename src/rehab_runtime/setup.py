from setuptools import find_packages, setup

package_name = "rehab_runtime"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Rehab AAN team",
    maintainer_email="rehab@example.org",
    description="The runtime every node of the AAN graph needs and nothing more: the node base, message conversion and validation (stamps onto the core's tick grid), topics and QoS, parameters declared from the graph's schema (the core's experiment and the graph's settings), the Jazzy main() runner, the teardown turn and the machine's domain lock.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": []},
)
