from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["numpy", "scipy", "trimesh", "rbot_geometry", "rbot_kinematics", "rbot_msgs_py"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="rbot-sim and the demo nodes: sensor data with a known ground truth over real topics.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-sim = rbot_sim:sim_node_main",
            "rbot-sim-calibration = rbot_sim:calibration_node_main",
            "cloud_summary_node = rbot_sim:cloud_summary_node_main",
            "cloud_publisher_node = rbot_sim:cloud_publisher_node_main",
        ],
    },
)
