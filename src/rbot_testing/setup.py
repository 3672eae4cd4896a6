from setuptools import find_packages, setup

package_name = "rbot_testing"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["numpy", "pytest", "rbot_bag", "rbot_msgs_py"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="A kit for topic-level tests of ROS 2 nodes: bag playback, collectors, truth comparison, "
                "an isolated ROS_DOMAIN_ID per session (pytest fixtures) and a launch action that plays a bag.",
    license="Apache-2.0",
    entry_points={
        "pytest11": ["rbot_testing = rbot_testing.plugin"],
    },
)
