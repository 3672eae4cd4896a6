from setuptools import find_packages, setup

package_name = "rbot_bag"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["*.xml"]},
    include_package_data=True,
    install_requires=[
        "backports.zstd; python_version < '3.14'", "lz4", "mcap", "numpy", "rosbags", "ruamel.yaml", "PyYAML",
    ],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="rbot-bag: record, play, inspect, convert and reindex rosbag2 (mcap, db3) bags.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-bag = rbot_bag.cli:main",
        ],
    },
)
