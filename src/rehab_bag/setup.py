from setuptools import find_packages, setup

package_name = "rehab_bag"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["config/foxglove_layout.json"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Rehab AAN team",
    maintainer_email="rehab@example.org",
    description="Recording and reading the graph's traffic: rosbag2-shaped MCAP writing, reading and recovery (no rclpy), the bag_recorder node, the bag tools (info, report, export, recover) and the check of a bag against what the graph published.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["bag_recorder = rehab_bag.recorder:main", "live_view = rehab_bag.live_view:main"]},
)
