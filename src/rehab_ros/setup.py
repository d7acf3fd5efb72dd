from setuptools import find_packages, setup

package_name = "rehab_ros"

setup(
    name=package_name,
    version="0.1.0",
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
    description="ROS 2 glue shared by the AAN nodes: parameters from the core schema, message conversion, lockstep gating, multi-node processes, MCAP recorder, sessions and bag tools.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "graph = rehab_ros.graph:main",
            "bag_recorder = rehab_ros.recorder:main",
            "ring_bench = rehab_ros.ring:main",
        ],
    },
)
