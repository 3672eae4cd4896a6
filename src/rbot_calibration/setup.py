from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_calibration"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "matplotlib", "rbot_geometry", "rbot_kinematics",
                      "rbot_msgs_py", "rbot_registration", "rbot_bag"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="Hand-eye (AX = XB) and robot-world-hand-eye (AX = YB) calibration with honest accuracy figures.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-handeye = rbot_calibration.cli:main",
            "handeye_node = rbot_calibration.nodes:handeye_node_main",
            "calibration_publisher = rbot_calibration.nodes:calibration_publisher_main",
        ],
    },
)
