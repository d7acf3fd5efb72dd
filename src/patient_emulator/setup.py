from setuptools import find_packages, setup

package_name = "patient_emulator"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Rehab AAN team",
    maintainer_email="rehab@example.org",
    description="Patient emulator node: publishes the interaction torques of the scenario's profile.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "patient_emulator = patient_emulator.patient_node:main",
        ],
    },
)
