from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_msgs_py"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    package_data={package_name: ["data/*", "data/**/*"]},
    include_package_data=True,
    install_requires=["numpy", "plyfile", "pypcd4", "python-neo-lzf", "rbot_geometry"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="Conversions between ROS 2 messages or files and numpy arrays, and the node plumbing every rbot "
                "node shares.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
        ],
    },
)
