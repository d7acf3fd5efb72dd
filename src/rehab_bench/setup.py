from setuptools import find_packages, setup

package_name = "rehab_bench"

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
    description="Benchmarks of the AAN graph: the bare rclpy ring of the graph's shape (ring_bench), graph against ring in every layout, the Python per tick of each callback, and the DDS teardown hang count.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["ring_bench = rehab_bench.ring:main"]},
)
