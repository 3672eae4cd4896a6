from setuptools import find_packages, setup

package_name = "my_robot_tests"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", ["launch/my_robot.launch.py"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs pytest in this folder (pytest.ini)
    zip_safe=True,
    maintainer="you",
    maintainer_email="you@example.com",
    description="Example: topic-level tests of a robot's stack with rbot_testing.",
    license="Apache-2.0",
)
