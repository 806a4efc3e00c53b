from glob import glob

from setuptools import setup

package_name = "iht_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tactile IHT maintainers",
    maintainer_email="tactile-iht@example.com",
    description=open("package.xml").read().split("<description>")[1].split("</description>")[0],
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "recorder_node = iht_bringup.recorder_node:main",
            "viewer_node = iht_bringup.viewer_node:main",
            "sim_graph = iht_bringup.sim_graph:main",
            "replay_node = iht_bringup.replay_node:main",
        ],
    },
)
