from glob import glob

from setuptools import find_packages, setup

package_name = "rbot_registration"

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
    install_requires=[
        "numba", "numpy", "plyfile", "pykdtree", "scipy", "threadpoolctl", "tqdm", "trimesh",
        "rbot_geometry", "rbot_msgs_py",
    ],
    extras_require={"test": ["pytest"]},  # colcon test's pytest step: tests/colcon_package_tests.py
    zip_safe=True,
    maintainer="rbot maintainers",
    maintainer_email="rbot@example.com",
    description="Paired-point (Kabsch, Horn) and ICP registration with quality figures; the registration nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rbot-register = rbot_registration.cli:console_main",
            "paired_registration_node = rbot_registration.nodes:paired_registration_node_main",
            "icp_node = rbot_registration.nodes:icp_node_main",
        ],
    },
)
