from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    install_requires=["PyYAML", "rbot_kinematics", "rbot_msgs_py", "rbot_registration"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="rbot-bringup: every rbot node composed in one process from one params file.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-bringup = rbot_bringup.bringup:main",
        ],
    },
)
