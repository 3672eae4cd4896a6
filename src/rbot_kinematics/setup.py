from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_kinematics"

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
    package_data={package_name: ["data/*", "data/**/*"]},
    include_package_data=True,
    install_requires=["defusedxml", "numba", "numpy", "PyYAML", "rbot_geometry", "rbot_msgs_py"],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="Rigid-body motion, screws and product-of-exponentials forward kinematics; the fk_node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-fk = rbot_kinematics.cli:main",
            "fk_node = rbot_kinematics.nodes:fk_node_main",
        ],
    },
)
