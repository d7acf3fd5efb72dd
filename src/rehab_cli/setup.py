from setuptools import find_packages, setup

package_name = "rehab_cli"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools", "pyyaml"],
    zip_safe=True,
    maintainer="Rehab AAN team",
    maintainer_email="rehab@example.org",
    description="Tools for a running graph where ros2cli is not installed: topics (list, echo, pub) and running "
                "a package's executable, each finding the running session's domain by itself.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["rehab_topic = rehab_cli.topic:main", "rehab_run = rehab_cli.run:main",
                                          "rehab_trial = rehab_cli.trial:main"]},
)
