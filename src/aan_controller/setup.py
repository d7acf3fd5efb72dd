from setuptools import find_packages, setup

package_name = "aan_controller"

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
    description="Impedance controller with trial-wise stiffness updates (eq. 7) and the momentum-based Kalman force observer.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "aan_controller = aan_controller.controller_node:main",
            "force_observer = aan_controller.observer_node:main",
            "trial_action = aan_controller.trial_action:main",
        ],
    },
)
